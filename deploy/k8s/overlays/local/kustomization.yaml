# One machine (kind, minikube, k3s, Docker Desktop) with the images that `docker compose build`
# made: kubectl apply -k deploy/k8s/overlays/local   (docs/deploy.md)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: vlmpc
resources:
  - namespace.yaml
  - ../../base
# compose's image names; a cluster with a registry sets newName/newTag to its own
images:
  - { name: vlmpc-sim, newTag: latest }
  - { name: vlmpc-vlm_gateway, newTag: latest }
  - { name: vlmpc-predictor, newTag: latest }
  - { name: vlmpc-planner, newTag: latest }
patches:
  # one node: a ReadWriteOnce volume is shared by every planner pod on it
  - target: { kind: PersistentVolumeClaim, name: vlmpc-runs }
    patch: |-
      - { op: replace, path: /spec/accessModes, value: [ReadWriteOnce] }
      - { op: replace, path: /spec/resources/requests/storage, value: 2Gi }
  # the predictor may grow to 4 replicas of 1-2 CPUs here, not the base's 8
  - target: { kind: HorizontalPodAutoscaler, name: predictor }
    patch: |-
      - { op: replace, path: /spec/maxReplicas, value: 4 }
