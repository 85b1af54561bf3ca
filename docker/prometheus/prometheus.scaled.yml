# Prometheus of compose.scaled.yaml: each API replica's /metrics and the workers' metrics port
# (GEARWATCH_WORKER_METRICS_PORT, 9191; Docker's DNS gives every worker replica), with the Bearer
# token of GEARWATCH_METRICS_TOKEN, mounted as the secret metrics_token.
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
      - targets: ["api-1:8000", "api-2:8000"]
  - job_name: gearwatch-workers
    metrics_path: /metrics
    dns_sd_configs:
      - names: ["worker"]
        type: A
        port: 9191
