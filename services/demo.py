"""The README's main job (``make demo``): bring the stack up on the embedded defaults and use it.

Starts the four services as local processes (``local`` VLM backend; Redis if ``REDIS_URL``
answers, the in-process cache otherwise), checks every ``/readyz`` and reports, then stops them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import httpx

from services.launcher import Stack


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    stack = Stack(log_dir=args.out / "logs", ready_timeout_s=180.0)
    print("starting sim, vlm_gateway, predictor, planner ...", flush=True)
    with stack:
        print(f"cache: {stack.cache}")
        with httpx.Client(timeout=10.0) as client:
            for name, url in stack.urls().items():
                r = client.get(f"{url}/readyz")
                print(f"  {name:<12} {url}/readyz -> {r.status_code} {r.json().get('checks')}")
                if r.status_code != 200:
                    return 1
    print("all services were ready; stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
