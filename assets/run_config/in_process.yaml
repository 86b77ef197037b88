# Run every step of a headless job in one process (dagster-notes §1.1: ~2x faster than multiprocess).
execution:
  config:
    in_process: {}
