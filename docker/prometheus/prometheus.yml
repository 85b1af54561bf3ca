# Prometheus scrapes gearwatch's /metrics (see service/metrics.py for the series) with the Bearer
# token of GEARWATCH_METRICS_TOKEN, which compose mounts as the secret metrics_token.
global:
  scrape_interval: 30s
  evaluation_interval: 30s
scrape_configs:
  - job_name: gearwatch
    metrics_path: /metrics
    authorization:
      type: Bearer
      credentials_file: /run/secrets/metrics_token
    static_configs:
      - targets: ["api:8000"]
