# the planner's episode outputs (trace, GIF), shared by all planner replicas
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: vlmpc-runs
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: { storage: 10Gi }
