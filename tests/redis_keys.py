"""The real Redis the tests use: is it up, and removing what a test wrote under its prefix."""

from __future__ import annotations

import contextlib
import os

import redis

REDIS_URL = os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0")


def redis_up(url: str = REDIS_URL) -> bool:
    try:
        return bool(redis.Redis.from_url(url, socket_timeout=0.5).ping())
    except (redis.RedisError, OSError):
        return False


def delete_keys(pattern: str, url: str = REDIS_URL) -> None:
    """Every key matching ``pattern`` (a test's own prefix and ``*``); Redis down is no error."""
    r = redis.Redis.from_url(url)
    with contextlib.suppress(redis.RedisError, OSError):
        for key in r.scan_iter(pattern):
            r.delete(key)
    r.close()
