# Scales on CPU: a busy worker uses the pod's two cores (200% of the 1-CPU request), an idle
# one almost nothing. Needs metrics-server.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: trigrasp}
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
    # On the service's own queue instead (or as well): requests waiting for a worker, the
    # exported gauge trigrasp_queue_depth, served to the HPA as a per-pod custom metric by a
    # custom-metrics adapter (e.g. prometheus-adapter with a rule
    #   seriesQuery: 'trigrasp_queue_depth{namespace!="",pod!=""}'
    #   resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
    #   metricsQuery: 'max_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
    # ). Two waiting requests per pod add two inferences (the time of one: docs/benchmarks.md)
    # to a request's latency.
    # - type: Pods
    #   pods:
    #     metric: {name: trigrasp_queue_depth}
    #     target: {type: AverageValue, averageValue: "2"}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
