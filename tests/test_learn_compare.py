"""The chapter's comparisons: Table III's arithmetic, recomputed from the printed table."""
from __future__ import annotations

import pytest

from pinnvs.learn.compare import TABLE_III_PAPER, table_iii_claims


def test_table_iii_claims_from_the_printed_table():
    c = table_iii_claims(TABLE_III_PAPER)
    # 35.3 %: the mean of the PINN column's five step-to-step increases
    assert c["pinn_increase_pct"] == pytest.approx(
        100 * sum(b / a - 1 for a, b in zip((268, 426, 551, 724, 908),
                                            (426, 551, 724, 908, 1193))) / 5)
    assert round(c["pinn_increase_pct"], 1) == 35.3
    # KNODE: the same mean is 46.8 %, not the printed 48.76 %
    assert round(c["knode_increase_pct"], 1) == 46.8
    assert round(c["gap_low_eps_pct"]) == 48 and round(c["gap_high_eps_pct"], 1) == 120.7


def test_table_iii_claims_on_a_known_table():
    c = table_iii_claims({"PINN": (1, 2, 4), "KNODE": (2, 4, 8)})
    assert c == {"pinn_increase_pct": 100.0, "knode_increase_pct": 100.0,
                 "gap_low_eps_pct": 100.0, "gap_high_eps_pct": 100.0}
