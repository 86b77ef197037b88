# Broker and result backend of the dagster-celery workers (same block as the celery executor's config).
execution:
  config:
    broker:
      env: CELERY_BROKER_URL
    backend:
      env: CELERY_BACKEND_URL
