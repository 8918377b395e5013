"""What the ZL papers say the network does, measured on the simulated behaviour of 50 agents.

Which paradigm works under which reading and parameter set is in docs/model.md; each test names
its set.  Table 3 + the per-move trace reset: avoidance (free-path toy).  CLASSICAL_PARAMS (Table 3
with η_d = 0.05, US intensity 1; stated in zltorch/paradigms.py): acquisition, extinction,
blocking, appetitive reward learning.
"""

import torch

from zltorch import ZLNetwork, ZLParams
from zltorch.paradigms import (
    CLASSICAL_PARAMS,
    ClassicalSchedule,
    classical_trials,
    free_path_task,
    reward_task,
)

B = 50
PAIRING = ClassicalSchedule(cs_columns=(0,), us=True)
US_ONLY = ClassicalSchedule(cs_columns=(), us=True)


def net(params, n_cs=2, us="aversive"):
    return ZLNetwork(n_cs, 3, params, us=us)


def test_acquisition_exceeds_us_only_control():
    """P just before the US rises over CS-US pairings, more than in a US-only control, whether or
    not the US trace is carried between trials (so it is the CS's association that rises)."""
    g = torch.Generator().manual_seed(0)
    paired, _ = classical_trials(net(CLASSICAL_PARAMS), 30, PAIRING, batch=B, generator=g)
    for reset in (True, False):
        control, _ = classical_trials(net(CLASSICAL_PARAMS), 30, US_ONLY, batch=B,
                                      reset_traces=reset, generator=g)
        assert (paired[-1] > control[-1] + 0.5).all()
    assert paired[0].mean() < 0.05 and paired[-1].mean() > 0.7


def test_table3_shows_no_anticipatory_acquisition_under_the_move_reset():
    """The documented negative finding: with Table 3 (η_d = 1.5) the CS-only steps before the US
    erase the CS's strength, and P before the US stays at or below its naive value."""
    g = torch.Generator().manual_seed(0)
    paired, _ = classical_trials(net(ZLParams()), 30, PAIRING, batch=B, generator=g)
    assert paired[-1].max() <= paired[0].min() + 1e-6


def test_extinction():
    g = torch.Generator().manual_seed(0)
    n = net(CLASSICAL_PARAMS)
    acquired, state = classical_trials(n, 30, PAIRING, batch=B, generator=g)
    extinct, _ = classical_trials(n, 30, ClassicalSchedule(cs_columns=(0,), us=False),
                                  state=state, generator=g)
    assert (extinct[-1] < 0.2 * acquired[-1]).all()
    assert (extinct[1:] <= extinct[:-1] + 1e-9).all()   # P falls monotonically when US is omitted


def test_blocking():
    """B added to an already predictive A gains much less than B trained alone, and less than B
    trained in compound without A's pre-training (so it is not mere overshadowing)."""
    g = torch.Generator().manual_seed(0)
    test_b = ClassicalSchedule(cs_columns=(1,), us=False)
    n = net(CLASSICAL_PARAMS, n_cs=3)
    _, s = classical_trials(n, 30, ClassicalSchedule(cs_columns=(0,)), batch=B, generator=g)
    _, s = classical_trials(n, 30, ClassicalSchedule(cs_columns=(0, 1)), state=s, generator=g)
    blocked, _ = classical_trials(n, 1, test_b, state=s, generator=g)
    _, s = classical_trials(n, 30, ClassicalSchedule(cs_columns=(0, 1)), batch=B, generator=g)
    compound, _ = classical_trials(n, 1, test_b, state=s, generator=g)
    _, s = classical_trials(n, 30, ClassicalSchedule(cs_columns=(1,)), batch=B, generator=g)
    alone, _ = classical_trials(n, 1, test_b, state=s, generator=g)
    assert (blocked[0] < 0.2 * alone[0]).all()
    assert (blocked[0] < compound[0]).all()


def test_avoidance_free_path_toy_under_table3():
    """Table 3, per-move trace reset: the safe response in >= 90 % of moves within 300 moves."""
    g = torch.Generator().manual_seed(0)
    correct, _ = free_path_task(net(ZLParams(), n_cs=4), 400, batch=B, generator=g)
    assert correct[300:].float().mean() >= 0.9
    assert correct[:20].float().mean() < 0.8     # it is learned, not there from the start


def test_literal_reading_without_trace_reset_stays_at_chance():
    """The documented negative finding: traces carried across moves, the network does not learn."""
    g = torch.Generator().manual_seed(0)
    correct, _ = free_path_task(net(ZLParams(trace_reset="never"), n_cs=4), 600, batch=B,
                                generator=g)
    assert abs(correct[300:].float().mean().item() - 1 / 3) < 0.05


def test_appetitive_reward_learning():
    """CLASSICAL_PARAMS, appetitive US: the rewarded response comes to dominate (>= 90 %)."""
    g = torch.Generator().manual_seed(0)
    chosen, _ = reward_task(net(CLASSICAL_PARAMS, us="appetitive"), 200, batch=B, generator=g)
    assert chosen[100:].float().mean() >= 0.9
    assert chosen[:3].float().mean() < 0.7
