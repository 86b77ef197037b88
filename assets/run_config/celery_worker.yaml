# Broker and result backend of the dagster-celery workers (same block as the celery executor's config in
# assets/celery_definitions.py; keep the two config_source blocks identical).
execution:
  config:
    broker:
      env: CELERY_BROKER_URL
    backend:
      env: CELERY_BACKEND_URL
    config_source:
      # A worker takes a step off the queue only when it can start it: with early acknowledgement a busy
      # one-thread worker would hold the next training step back while another worker sits idle.
      task_acks_late: true
      worker_prefetch_multiplier: 1
      broker_transport_options:
        # Redis hands an unacknowledged task to another worker after this many seconds; a paper-preset
        # GAIL training step runs for hours, so it must be longer than any step.
        visibility_timeout: 172800
        max_retries: 3
        interval_start: 0
        interval_step: 0.2
        interval_max: 0.5
