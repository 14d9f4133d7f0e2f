# the VLM prompts behind REST; stateless (answers cached in Redis), so any replica serves any call
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vlm-gateway
  labels: { app.kubernetes.io/name: vlm-gateway }
spec:
  replicas: 2
  selector:
    matchLabels: { app.kubernetes.io/name: vlm-gateway }
  template:
    metadata:
      labels: { app.kubernetes.io/name: vlm-gateway }
    spec:
      # no SERVICE_PORT-style variables: they would collide with the services' own settings
      # (a Service named `planner` would inject PLANNER_PORT=tcp://…)
      enableServiceLinks: false
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: { app.kubernetes.io/name: vlm-gateway }
      containers:
        - name: vlm-gateway
          image: vlmpc-vlm_gateway
          imagePullPolicy: IfNotPresent
          ports: [{ name: http, containerPort: 8001 }]
          envFrom: [{ configMapRef: { name: vlmpc-settings } }]
          env:
            - name: OPENAI_API_KEY
              valueFrom: { secretKeyRef: { name: vlmpc-api-keys, key: OPENAI_API_KEY, optional: true } }
            - name: DINOX_API_TOKEN
              valueFrom: { secretKeyRef: { name: vlmpc-api-keys, key: DINOX_API_TOKEN, optional: true } }
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          # start-up (imports, weights) may take a minute on a busy node; liveness waits for it
          startupProbe:
            httpGet: { path: /healthz, port: http }
            periodSeconds: 5
            failureThreshold: 36
          livenessProbe:
            httpGet: { path: /healthz, port: http }
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          readinessProbe:
            httpGet: { path: /readyz, port: http }
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests: { cpu: "100m", memory: 256Mi }
            limits: { cpu: "1", memory: 512Mi }
---
apiVersion: v1
kind: Service
metadata:
  name: vlm-gateway
  labels: { app.kubernetes.io/name: vlm-gateway }
spec:
  selector: { app.kubernetes.io/name: vlm-gateway }
  ports: [{ name: http, port: 8001, targetPort: http }]
---
# voluntary evictions (node drains) leave at least one replica serving
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: vlm-gateway
spec:
  minAvailable: 1
  selector:
    matchLabels: { app.kubernetes.io/name: vlm-gateway }
