"""What the OpenAPI document of every service declares, and the ``Allow`` header it answers with.

The shared app factory calls :func:`install_openapi` once: every error response an operation can
give is declared there with the :class:`~services.common.schemas.Problem` body it carries, so a
client (or a fuzzer) reading the document sees the same status codes the service serves.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from services.common.problems import PROBLEM_MEDIA_TYPE, TITLES
from services.common.schemas import Problem

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}
_FASTAPI_422 = "#/components/schemas/HTTPValidationError"


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """A route's ``responses=``: the problem statuses it serves beyond the generic ones.

    The factory adds to every operation the statuses any of them can give: 422 where it takes
    parameters or a body, 413 where it takes a body, 404 where its path names a resource.
    """
    return {s: {"description": TITLES.get(s, "Error")} for s in statuses}


def _generic_statuses(op: dict[str, Any]) -> set[int]:
    params = op.get("parameters", [])
    body = "requestBody" in op
    out = {422} if params or body else set()
    if body:
        out.add(413)
    if any(p.get("in") == "path" for p in params):
        out.add(404)
    return out


def _as_problem(response: dict[str, Any], status: int) -> dict[str, Any]:
    """Keep a declared non-problem body (``/readyz``'s 503 is a Readiness); else a Problem."""
    content = response.get("content", {})
    schemas = [c.get("schema", {}) for c in content.values()]
    own = [s for s in schemas if s and s.get("$ref") not in (_FASTAPI_422, PROBLEM_REF["$ref"])]
    if own:
        return response
    desc = response.get("description")
    if not desc or desc == "Validation Error":
        desc = TITLES.get(status, "Error")
    return {
        **response,
        "description": desc,
        "content": {PROBLEM_MEDIA_TYPE: {"schema": PROBLEM_REF}},
    }


def declare_problems(spec: dict[str, Any]) -> dict[str, Any]:
    """Declare every problem response of every operation with the Problem schema, once."""
    for item in spec.get("paths", {}).values():
        for op in item.values():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            for status in _generic_statuses(op):
                responses.setdefault(str(status), {})
            for code, response in list(responses.items()):
                if code.isdigit() and int(code) >= 400:
                    responses[code] = _as_problem(response, int(code))
    schemas = spec.setdefault("components", {}).setdefault("schemas", {})
    schemas["Problem"] = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
    for unused in ("HTTPValidationError", "ValidationError"):
        referenced = f"#/components/schemas/{unused}" in str(spec["paths"])
        if not referenced:
            schemas.pop(unused, None)
    return spec


def install_openapi(app: FastAPI) -> None:
    """Replace ``app.openapi`` with a generator whose output declares the problem responses."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            spec = get_openapi(
                title=app.title,
                version=app.version,
                description=app.description,
                routes=app.routes,
            )
            app.openapi_schema = declare_problems(spec)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
