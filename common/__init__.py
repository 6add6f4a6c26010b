"""The floor every package stands on: files, checkpoints, pools, statistics, seeds."""
