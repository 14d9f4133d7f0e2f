import pytest

from services.common.seeds import SPLITS, split_of, split_seeds


def test_splits_are_disjoint_and_cover_their_seeds() -> None:
    names = list(SPLITS)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not set(SPLITS[a]) & set(SPLITS[b]), (a, b)
    assert split_of(0) == "dev" and split_of(10_005) == "train" and split_of(20_000) == "test"
    assert split_of(10**9) is None


def test_split_seeds_takes_a_prefix_and_refuses_overflow() -> None:
    assert split_seeds("test", 3) == [20_000, 20_001, 20_002]
    assert split_seeds("train", 2, offset=5) == [10_005, 10_006]
    with pytest.raises(ValueError, match="unknown seed split"):
        split_seeds("val", 3)
    with pytest.raises(ValueError, match="holds"):
        split_seeds("dev", 10_001)
