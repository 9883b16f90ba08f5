# Prometheus alerting rules for itdnet (deploy/README.md). Load with `rule_files:` in
# prometheus.yml; the scrape job is assumed to be named `itdnet`.
groups:
  - name: itdnet
    rules:
      - alert: ItdnetDown
        expr: up{job="itdnet"} == 0
        for: 2m
        labels:
          severity: page
        annotations:
          summary: "itdnet on {{ $labels.instance }} does not answer /metrics"

      - alert: ItdnetQueryLatencyOverBudget
        # The service's budget (issue 17): p99 of a query at most 50 ms under load.
        expr: >
          histogram_quantile(0.99, sum by (instance, le)
            (rate(itdnet_http_request_duration_seconds_bucket{route="/v1/maps/{id}/query"}[5m])))
          > 0.05
        for: 10m
        labels:
          severity: page
        annotations:
          summary: "itdnet query p99 {{ $value | humanizeDuration }} on {{ $labels.instance }} (budget 50 ms)"

      - alert: ItdnetMatchRatioCollapse
        # Most answers no longer match: a sensor or intensity scale the graphs were not
        # made for, new graphs against an old map, or a map of the wrong place. Only on a
        # map that is queried (over 0.05 queries/s).
        expr: >
          (sum by (instance, map) (rate(itdnet_query_answers_total{match="true"}[15m]))
            / sum by (instance, map) (rate(itdnet_query_answers_total[15m])) < 0.5)
          and sum by (instance, map) (rate(itdnet_query_answers_total[15m])) > 0.05
        for: 15m
        labels:
          severity: ticket
        annotations:
          summary: "only {{ $value | humanizePercentage }} of queries to map {{ $labels.map }} match"

      - alert: ItdnetOverloaded
        # 503s: the concurrency gate's or the inference queue's bound is reached.
        expr: >
          sum by (instance) (rate(itdnet_http_request_duration_seconds_count{status="503"}[5m]))
            / sum by (instance) (rate(itdnet_http_request_duration_seconds_count[5m])) > 0.05
        for: 5m
        labels:
          severity: page
        annotations:
          summary: "{{ $value | humanizePercentage }} of requests to {{ $labels.instance }} answered 503"

      - alert: ItdnetDiskSpaceLow
        expr: itdnet_data_free_bytes / itdnet_data_size_bytes < 0.1
        for: 10m
        labels:
          severity: ticket
        annotations:
          summary: "itdnet's data disk on {{ $labels.instance }} is {{ $value | humanizePercentage }} free"

      - alert: ItdnetDiskFullIn24h
        expr: predict_linear(itdnet_data_free_bytes[6h], 24 * 3600) < 0
        for: 30m
        labels:
          severity: ticket
        annotations:
          summary: "at this rate itdnet's data disk on {{ $labels.instance }} fills within a day"
