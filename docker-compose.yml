# Redis + the four VLMPC services. `docker compose up` then REST on 127.0.0.1:8000-8003.
# Keys for remote VLMs (OPENAI_API_KEY, DINOX_API_TOKEN) are read from the caller's environment, and
# so is TORCH_INDEX_URL (where the torch builds find torch 2.13.0+cpu). Kubernetes: deploy/k8s/.

x-service: &service
  restart: unless-stopped
  environment: &urls
    PLANNER_URL: http://planner:8000
    GATEWAY_URL: http://vlm_gateway:8001
    PREDICTOR_URL: http://predictor:8002
    SIM_URL: http://sim:8003

# predictor and planner: two targets of one Dockerfile, whose shared stage holds torch; both get
# the same TORCH_INDEX_URL, so that stage (and its ~700 MB layer) is built and stored once
x-torch-build: &torch-build
  context: .
  dockerfile: services/torch.Dockerfile
  args:
    TORCH_INDEX_URL: ${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}

services:
  redis:
    image: redis:7
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  sim:
    <<: *service
    build: { context: ., dockerfile: services/sim/Dockerfile }
    ports: ["8003:8003"]
    environment:
      <<: *urls
      SIM_PORT: "8003"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8003/readyz"]
      interval: 10s
      timeout: 3s
      retries: 10
      start_period: 30s

  vlm_gateway:
    <<: *service
    build: { context: ., dockerfile: services/vlm_gateway/Dockerfile }
    ports: ["8001:8001"]
    environment:
      <<: *urls
      GATEWAY_PORT: "8001"
      REDIS_URL: redis://redis:6379/0
      OPENAI_API_KEY: ${OPENAI_API_KEY:-}
      DINOX_API_TOKEN: ${DINOX_API_TOKEN:-}
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8001/readyz"]
      interval: 10s
      timeout: 3s
      retries: 10
      start_period: 20s

  predictor:
    <<: *service
    build: { <<: *torch-build, target: predictor }
    ports: ["8002:8002"]
    environment:
      <<: *urls
      PREDICTOR_PORT: "8002"
      PREDICTOR_THREADS: "2"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8002/readyz"]
      interval: 10s
      timeout: 3s
      retries: 10
      start_period: 60s

  planner:
    <<: *service
    build: { <<: *torch-build, target: planner }
    ports: ["8000:8000"]
    environment:
      <<: *urls
      PLANNER_PORT: "8000"
      PLANNER_RUNS_DIR: /runs
      # episodes in Redis: a restarted (or second) planner container steps them on
      PLANNER_STATE_STORE: redis
      REDIS_URL: redis://redis:6379/0
      PLANNER_INSTANCE: planner
    volumes:
      - runs:/runs
    depends_on:
      redis: { condition: service_healthy }
      sim: { condition: service_healthy }
      vlm_gateway: { condition: service_healthy }
      predictor: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/readyz"]
      interval: 10s
      timeout: 3s
      retries: 10
      start_period: 20s

volumes:
  runs:
