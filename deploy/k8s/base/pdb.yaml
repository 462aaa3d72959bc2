# Voluntary disruptions (node drains, upgrades) take at most one pod at a time. maxUnavailable
# rather than minAvailable, so that a single replica (the GPU overlay) never blocks a drain.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
spec:
  maxUnavailable: 1
  # A pod that never became ready (failed start) may be evicted regardless of the budget.
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
