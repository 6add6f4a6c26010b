"""Closed-loop evaluation of a keypoint policy per symbolic action (`python -m policy.evaluate`):
one trial (`trials`), the run's report (`report`), the command line (`cli`)."""
