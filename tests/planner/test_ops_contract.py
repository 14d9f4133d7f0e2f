"""Shared ops contract (health, readiness, metrics, OpenAPI, problem+json) for planner."""

from services.planner.app import create_app
from tests.contract import check_ops_contract


def test_ops_contract() -> None:
    check_ops_contract(create_app(), "planner")
