apiVersion: v1
kind: Service
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
spec:
  type: ClusterIP
  selector: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
  ports:
    - {name: http, port: 80, targetPort: http, protocol: TCP}
