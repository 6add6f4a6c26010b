"""Training the policy: the trainer (`python -m policy.train`), the fine stage's caches and
training (`fine`), DAgger collection (`dagger`), descent samples (`descents`), the committed
checkpoint's recipe (`recipe`, `make_default`). Nothing here is imported by inference."""
