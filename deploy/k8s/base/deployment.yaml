# The grasp service on CPU nodes (native CPU backend). The GPU variant is the overlay in ../gpu.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: trigrasp}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: trigrasp}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Drain delay (readiness off, still serving) + in-flight requests must fit in here.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: trigrasp
          image: localhost/trigrasp:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - {name: http, containerPort: 8080}
          env:
            - {name: TRIGRASP_BACKEND, value: cpu}
            # bf16 on AMX CPUs (about 3x faster; accuracy within one crop per split, docs/accuracy.md), f32 elsewhere.
            - {name: TRIGRASP_PRECISION, value: auto}
            - {name: TRIGRASP_WORKERS, value: "1"}
            - {name: TRIGRASP_QUEUE, value: "16"}
            # At most this many bodies (each up to TRIGRASP_MAX_BODY_BYTES) in memory at once.
            - {name: TRIGRASP_MAX_IN_FLIGHT, value: "24"}
            - {name: TRIGRASP_MAX_BODY_BYTES, value: "33554432"}
            - {name: TRIGRASP_REQUEST_TIMEOUT_MS, value: "30000"}
            # Endpoints controllers take a few seconds to stop routing to a terminating pod.
            - {name: TRIGRASP_DRAIN_DELAY_MS, value: "5000"}
            - {name: TRIGRASP_SHUTDOWN_TIMEOUT_MS, value: "35000"}
            - {name: TRIGRASP_LOG_FORMAT, value: json}
          # Loading the weights and the warm-up inference: up to 3 minutes before liveness counts.
          startupProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 2
            failureThreshold: 90
          readinessProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /health/live, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
