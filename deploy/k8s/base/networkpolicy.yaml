# Ingress only to the API port (clients, and Prometheus scraping /metrics on the same port),
# from anywhere in the cluster; no egress at all: the service calls nothing (kubelet probes are
# not subject to NetworkPolicy). Narrow `from:` to your clients' namespaces where you can.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - {protocol: TCP, port: 8080}
