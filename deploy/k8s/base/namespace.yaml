# The service's own namespace. Pod Security Admission enforces the "restricted" profile: every
# pod here must run as non-root, without privilege escalation, with ALL capabilities dropped
# and the RuntimeDefault seccomp profile (the Deployment does).
apiVersion: v1
kind: Namespace
metadata:
  name: trigrasp
  labels:
    app.kubernetes.io/name: trigrasp
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: latest
    pod-security.kubernetes.io/warn: restricted
    pod-security.kubernetes.io/warn-version: latest
