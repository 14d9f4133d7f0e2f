"""Selection rules: what a VLMPC step executes given the candidates and their total cost."""

from __future__ import annotations

import pytest
import torch

from services.planner.selection import RULES, parse_spec, select
from services.planner.settings import PlannerSettings


def _candidates(n: int = 6, t: int = 3) -> torch.Tensor:
    seq = torch.zeros(n, t, 7)
    seq[:, :, 0] = torch.arange(n, dtype=torch.float32)[:, None]  # candidate i moves i along x
    seq[:, :, 6] = 1.0
    seq[2, :, 6] = 0.0  # the cheapest candidate below opens the gripper: blends take its command
    return seq


COST = torch.tensor([5.0, 4.0, 0.0, 1.0, 9.0, 2.0])  # n* = 2, then 3, 5, 1, 0, 4


def test_argmin_is_the_papers_n_star() -> None:
    pick = select("argmin", _candidates(), COST)
    assert pick.index == pick.best == 2 and torch.equal(pick.sequence, _candidates()[2])


def test_elite_averages_the_k_cheapest_and_keeps_n_stars_gripper() -> None:
    pick = select("elite:3", _candidates(), COST)
    assert pick.index is None and pick.best == 2
    assert pick.sequence[:, 0].tolist() == pytest.approx([(2 + 3 + 5) / 3] * 3)
    assert pick.sequence[:, 6].tolist() == [0.0, 0.0, 0.0]
    # k beyond N is all of them; k = 1 is n*'s sequence
    assert select("elite:99", _candidates(), COST).sequence[0, 0] == pytest.approx(2.5)
    assert torch.equal(select("elite:1", _candidates(), COST).sequence, _candidates()[2])


def test_softmin_weights_by_normalised_cost() -> None:
    seq, c = _candidates(), COST / 9.0  # costs normalised over the candidates
    w = torch.exp(-c / 0.1)
    want = float((w * torch.arange(6.0)).sum() / w.sum())
    assert select("softmin:0.1", seq, COST).sequence[0, 0].item() == pytest.approx(want)
    # a small temperature tends to n*, a large one to the plain mean
    assert select("softmin:0.001", seq, COST).sequence[0, 0].item() == pytest.approx(2.0)
    assert select("softmin:1000", seq, COST).sequence[0, 0].item() == pytest.approx(2.5, abs=1e-3)


def test_margin_keeps_mu_t_unless_n_star_is_clearly_cheaper() -> None:
    close = torch.tensor([0.5, 4.0, 0.0, 1.0, 9.0, 2.0])  # μ_t within 0.5/9 of n*
    assert select("margin:0.1", _candidates(), close).index == 0
    assert select("margin:0.01", _candidates(), close).index == 2
    assert select("margin:0.2", _candidates(), COST).index == 2  # 5/9 apart: n*


def test_a_flat_cost_executes_candidate_zero_whatever_the_rule() -> None:
    for spec in ("argmin", "elite:4", "softmin:0.1", "margin:0.2"):
        pick = select(spec, _candidates(), torch.zeros(6))
        assert pick.index == 0 and torch.equal(pick.sequence, _candidates()[0])


@pytest.mark.parametrize(
    ("spec", "message"),
    [("best", "unknown selection rule"), ("argmin:3", "takes no parameter"),
     ("elite:x", "must be a number"), ("softmin:0", "positive"), ("margin:inf", "finite")],
)  # fmt: skip
def test_bad_specs_are_refused_by_the_settings(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlannerSettings(selection=spec)


def test_every_rule_parses_with_its_default() -> None:
    for name, (_, default) in RULES.items():
        assert parse_spec(name) == (name, None if default is None else float(default))
