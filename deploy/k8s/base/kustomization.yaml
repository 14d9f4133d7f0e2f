# Redis and the four VLMPC services. Render: kubectl kustomize deploy/k8s/overlays/local
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs: { app.kubernetes.io/part-of: vlmpc }
    includeSelectors: false
resources:
  - redis.yaml
  - sim.yaml
  - vlm-gateway.yaml
  - predictor.yaml
  - planner.yaml
  - runs-pvc.yaml
# settings of every service (pydantic-settings reads them from the environment; each service
# ignores the others' prefixes); a change rolls the pods, as the generated name carries a hash
configMapGenerator:
  - name: vlmpc-settings
    envs: [settings.env]
# keys of the remote VLM backends; empty here (the `local` backend needs none), an overlay
# replaces them: see docs/deploy.md
secretGenerator:
  - name: vlmpc-api-keys
    literals: [OPENAI_API_KEY=, DINOX_API_TOKEN=]
