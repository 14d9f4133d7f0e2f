# predictor and planner, the two torch services: one shared base stage, so the ~700 MB torch layer
# is built and stored once. Build from the repository root, choosing the service by target:
#   docker build -f services/torch.Dockerfile --target predictor .    (or --target planner)
FROM python:3.11-slim AS torch-base

# where pip finds torch 2.13.0+cpu: the default index has only the multi-GB CUDA build
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_WAIT_POLICY=PASSIVE

RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 curl \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 10001 app
WORKDIR /app
# the locked versions (make lock), hash-checked, before the sources: a code change reuses this layer
COPY requirements/torch.txt requirements/
RUN pip install --no-cache-dir --require-hashes --no-deps --extra-index-url ${TORCH_INDEX_URL} \
    -r requirements/torch.txt
COPY pyproject.toml README.md ./
COPY services ./services
RUN pip install --no-cache-dir --no-deps --no-build-isolation .

FROM torch-base AS predictor
USER app
ENV PREDICTOR_HOST=0.0.0.0
EXPOSE 8002
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=5 \
    CMD curl -fsS http://127.0.0.1:8002/readyz || exit 1
CMD ["python", "-m", "services.predictor"]

FROM torch-base AS planner
RUN mkdir -p /runs && chown app /runs
USER app
ENV PLANNER_HOST=0.0.0.0
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=5 \
    CMD curl -fsS http://127.0.0.1:8000/readyz || exit 1
CMD ["python", "-m", "services.planner"]
