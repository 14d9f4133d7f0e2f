"""Shared ops contract (health, readiness, metrics, OpenAPI, problem+json) for sim."""

from services.sim.app import create_app
from tests.contract import check_ops_contract


def test_ops_contract() -> None:
    check_ops_contract(create_app(), "sim")
