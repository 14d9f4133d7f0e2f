"""Shared ops contract (health, readiness, metrics, OpenAPI, problem+json) for vlm_gateway."""

from services.vlm_gateway.app import create_app
from tests.contract import check_ops_contract


def test_ops_contract() -> None:
    check_ops_contract(create_app(), "vlm_gateway")
