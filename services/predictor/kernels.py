"""The predictor's compiled CPU kernels (``csrc/block_update.cpp``), built on first use.

``torch.utils.cpp_extension`` compiles it once per machine (~30 s, cached under
``TORCH_EXTENSIONS_DIR``, by default ``~/.cache/torch_extensions``); the service does this while
loading the weights, before ``/readyz`` turns ready. It is built for the host CPU
(``-march=native``: the sampling loop's gathers vectorise only so, 2× faster here than with
generic flags), so the build is named after the CPU's feature flags and a cache shared between
different machines never loads a binary built for another CPU. Where no C++ compiler is found the
build fails, :func:`module` answers ``None``, and the fast rollout uses its PyTorch form.

A build holds a ``lock`` file in its directory, and every other process waits for it to go. A
process killed while building (Ctrl-C in the first start) leaves it behind, and each later start
then waited forever (the launcher gave up after 300 s): a lock older than ``STALE_LOCK_S``, ten
builds' time, is taken to be such a leftover and removed.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import platform
import time
from pathlib import Path
from types import ModuleType

log = logging.getLogger(__name__)
SOURCE = Path(__file__).parent / "csrc" / "block_update.cpp"
STALE_LOCK_S = 300.0


def clear_stale_lock(build_dir: Path, max_age_s: float = STALE_LOCK_S) -> bool:
    """Remove ``build_dir/lock`` if older than ``max_age_s`` (a dead build's); True if so."""
    lock = build_dir / "lock"
    try:
        if time.time() - lock.stat().st_mtime <= max_age_s:
            return False
        lock.unlink()
    except FileNotFoundError:
        return False
    log.warning("removed a stale build lock (a build killed before it finished): %s", lock)
    return True


def _cpu_tag() -> str:
    """A short hash of the CPU's model and feature flags (the machine name when unknown)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        ident = "".join(sorted({ln for ln in lines if ln.startswith(("flags", "model name"))}))
    except OSError:
        ident = platform.processor() or platform.machine()
    return hashlib.sha256(ident.encode()).hexdigest()[:10]


@functools.cache
def module() -> ModuleType | None:
    """The compiled module (``block_update``, ``next_state``, ``avg_pool_state``,
    ``to_uint8_nhwc``), or ``None`` where it cannot be built."""
    try:
        from torch.utils.cpp_extension import _get_build_directory, load

        name = f"dmvfn_block_update_{_cpu_tag()}"
        clear_stale_lock(Path(_get_build_directory(name, verbose=False)))
        module: ModuleType = load(
            name,
            [str(SOURCE)],
            extra_cflags=["-O3", "-march=native"],
            verbose=False,
        )
        return module
    except (OSError, RuntimeError, ImportError) as e:  # no compiler, headers or ninja
        log.warning("predictor kernel not built, using the PyTorch form: %s", str(e)[-300:])
        return None
