apiVersion: v1
kind: Service
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp}
spec:
  type: ClusterIP
  selector: {app.kubernetes.io/name: trigrasp}
  ports:
    - {name: http, port: 80, targetPort: http}
