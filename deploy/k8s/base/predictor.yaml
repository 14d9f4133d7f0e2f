# DMVFN-Act video prediction on the CPU; stateless, scaled by the HorizontalPodAutoscaler below
# on CPU (no `replicas` here: the HPA owns it, and an apply would otherwise reset it)
apiVersion: apps/v1
kind: Deployment
metadata:
  name: predictor
  labels: { app.kubernetes.io/name: predictor }
spec:
  selector:
    matchLabels: { app.kubernetes.io/name: predictor }
  template:
    metadata:
      labels: { app.kubernetes.io/name: predictor }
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
            matchLabels: { app.kubernetes.io/name: predictor }
      containers:
        - name: predictor
          image: vlmpc-predictor
          imagePullPolicy: IfNotPresent
          ports: [{ name: http, containerPort: 8002 }]
          envFrom: [{ configMapRef: { name: vlmpc-settings } }]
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
            requests: { cpu: "1", memory: 1Gi }
            limits: { cpu: "2", memory: 2Gi }
---
apiVersion: v1
kind: Service
metadata:
  name: predictor
  labels: { app.kubernetes.io/name: predictor }
spec:
  selector: { app.kubernetes.io/name: predictor }
  ports: [{ name: http, port: 8002, targetPort: http }]
---
# voluntary evictions (node drains) leave at least one replica serving
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: predictor
spec:
  minAvailable: 1
  selector:
    matchLabels: { app.kubernetes.io/name: predictor }
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: predictor
spec:
  scaleTargetRef: { apiVersion: apps/v1, kind: Deployment, name: predictor }
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        # of the 1-CPU request: a batched 64×5 rollout keeps a replica near 2 CPUs while it runs
        target: { type: Utilization, averageUtilization: 70 }
  behavior:
    # rollouts come in bursts (one per MPC step); wait before giving replicas back
    scaleDown: { stabilizationWindowSeconds: 300 }
