# The grasp service on CPU nodes (native CPU backend). The GPU variant is the overlay in ../gpu.
# Namespace and image tag come from kustomization.yaml; the replica count from the
# HorizontalPodAutoscaler (hpa.yaml), so `kubectl apply` does not reset it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: trigrasp
  labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
spec:
  revisionHistoryLimit: 5
  selector:
    matchLabels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
      annotations:
        # Prometheus' kubernetes_sd "pod" role with the usual relabelling scrapes /metrics.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # The service calls no Kubernetes API: no token in the pod.
      automountServiceAccountToken: false
      # No *_SERVICE_HOST/*_PORT variables: a Service named trigrasp would add TRIGRASP_PORT etc.
      enableServiceLinks: false
      # Drain delay (readiness off, still serving) + in-flight requests must fit in here.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      # Replicas on different nodes where the cluster has them.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: {app.kubernetes.io/name: trigrasp, trigrasp/variant: cpu}
      containers:
        - name: trigrasp
          # Tag pinned in kustomization.yaml (images:), to the crate's version in Cargo.toml.
          image: localhost/trigrasp
          # The image is built and loaded locally (deploy/build-image.sh), not pulled.
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - {name: http, containerPort: 8080, protocol: TCP}
          env:
            - {name: TRIGRASP_BACKEND, value: cpu}
            # bf16 on AMX CPUs (about 3x faster; accuracy within one crop per split, docs/accuracy.md), f32 elsewhere.
            - {name: TRIGRASP_PRECISION, value: auto}
            - {name: TRIGRASP_WORKERS, value: "1"}
            - {name: TRIGRASP_QUEUE, value: "16"}
            # Memory bound: at most 24 bodies of at most 16 MiB each (384 MiB) in memory at once,
            # plus one decode per worker (deploy/README.md, "Resources").
            - {name: TRIGRASP_MAX_IN_FLIGHT, value: "24"}
            - {name: TRIGRASP_MAX_BODY_BYTES, value: "16777216"}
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
          # Figures and their sources: deploy/README.md, "Resources". The CPU limit is also the
          # native backend's thread count (Rust reads the cgroup quota).
          resources:
            requests: {cpu: "1", memory: 256Mi}
            limits: {cpu: "2", memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            # Scratch space under the read-only root; the gpu image's XDG_RUNTIME_DIR (Vulkan loader).
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
