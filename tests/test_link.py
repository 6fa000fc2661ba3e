"""The link core: statistics match the configuration, netem-like mechanics, determinism, config validation."""
import math

import numpy as np
import pytest
from scipy import integrate, special

from services.link import HIST_EDGES_S, Link, LinkConfig, LinkPair, visible_tick
from services.link.netem import table_value
from services.messages import LinkStats

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

DT = 0.02  # 50 Hz
N = 10_000


def run(cfg: LinkConfig, seed: int = 1, n: int = N, nbytes: int = 100):
    link = Link(cfg, np.random.default_rng(seed))
    return link, [link.send(k * DT, nbytes) for k in range(n)]


def first_delays(out):
    return np.array([d[0] - k * DT for k, d in enumerate(out) if d])


def bursts(lost):
    """Lengths of runs of consecutive lost messages."""
    runs, c = [], 0
    for x in lost:
        if x:
            c += 1
        elif c:
            runs.append(c)
            c = 0
    if c:
        runs.append(c)
    return runs


# ---- delay and jitter -------------------------------------------------------------------------------------------

def pareto_moments():
    """Mean and std of netem's pareto table value: Y = (min(X, 4.5) - 1.5) * 4/3, X ~ Pareto(x_m=1, alpha=3).

    The clip at 4 (netem's s16 table limit) is X clipped at c = 4.5: E[min(X,c)] = 1.5 - 0.5/c^2,
    E[min(X,c)^2] = 3 - 2/c.
    """
    c = 4.5
    m1, m2 = 1.5 - 0.5 / c**2, 3.0 - 2.0 / c
    return (m1 - 1.5) * 4 / 3, math.sqrt(m2 - m1**2) * 4 / 3


def paretonormal_moments():
    """Same for (normal + 3 pareto) / 4 at the same quantile, by quadrature (independent of the code's table)."""
    def q(v):
        z = min(max(special.ndtri(v), -4.0), 4.0)
        p = min(((1 - v) ** (-1 / 3) - 1.5) * 4 / 3, 4.0)
        return min(max((z + 3 * p) / 4, -4.0), 4.0)

    pts = [1e-6, 0.5, 1 - 1 / 91.125]
    m1 = integrate.quad(q, 0, 1, points=pts, limit=200)[0]
    m2 = integrate.quad(lambda v: q(v) ** 2, 0, 1, points=pts, limit=200)[0]
    return m1, math.sqrt(m2 - m1**2)


@pytest.mark.parametrize(
    "distribution, mean_unit, std_unit",
    [
        ("uniform", 0.0, 1 / math.sqrt(3)),  # delay +- jitter
        ("normal", 0.0, 1.0),  # jitter is sigma
        ("pareto", *pareto_moments()),
        ("paretonormal", *paretonormal_moments()),
    ],
)
def test_delay_distribution_matches_config(distribution, mean_unit, std_unit):
    delay, jitter = 0.1, 0.01
    _, out = run(LinkConfig(delay=delay, jitter=jitter, distribution=distribution))
    d = first_delays(out)
    assert len(d) == N
    assert d.mean() == pytest.approx(delay + jitter * mean_unit, rel=0.02)
    assert d.std() == pytest.approx(jitter * std_unit, rel=0.05)


def test_table_values_are_netem_ranges():
    v = np.linspace(0, 1, 10_001)[:-1]
    assert min(table_value("uniform", x) for x in v) == -1.0
    assert max(abs(table_value("normal", x)) for x in v) <= 4.0
    assert min(table_value("pareto", x) for x in v) == pytest.approx(-2 / 3)
    assert max(table_value("pareto", x) for x in v) == 4.0


def test_fixed_delay_and_perfect_link():
    _, out = run(LinkConfig(delay=0.05), n=100)
    assert all(d == [pytest.approx(k * DT + 0.05)] for k, d in enumerate(out))
    _, out = run(LinkConfig(), n=100)
    assert all(d == [k * DT] for k, d in enumerate(out))


def test_delay_correlation_keeps_marginal_and_correlates():
    delay, jitter = 0.1, 0.01
    _, out = run(LinkConfig(delay=delay, jitter=jitter, delay_correlation=50, distribution="normal"))
    d = first_delays(out)
    assert d.mean() == pytest.approx(delay, rel=0.02)
    assert d.std() == pytest.approx(jitter, rel=0.05)
    assert np.corrcoef(d[1:], d[:-1])[0, 1] > 0.3
    _, out = run(LinkConfig(delay=delay, jitter=jitter, distribution="normal"))
    assert abs(np.corrcoef(first_delays(out)[1:], first_delays(out)[:-1])[0, 1]) < 0.05


def test_negative_delay_is_clipped_to_send_time():
    _, out = run(LinkConfig(delay=0.001, jitter=0.01), n=1000)
    assert all(d[0] >= k * DT for k, d in enumerate(out))


# ---- loss -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("correlation", [0.0, 25.0, 60.0])
def test_bernoulli_loss_rate(correlation):
    # correlation shrinks the effective sample, so correlated runs are longer
    link, out = run(LinkConfig(loss=10, loss_correlation=correlation), n=N if correlation == 0 else 4 * N)
    lost = [not d for d in out]
    assert np.mean(lost) == pytest.approx(0.10, abs=0.01)
    mean_burst = np.mean(bursts(lost))
    if correlation == 0:
        assert mean_burst == pytest.approx(1 / 0.9, rel=0.05)  # geometric runs
    else:
        assert mean_burst > 1.1 / 0.9  # correlation makes losses come in bursts
    assert link.stats.dropped == sum(lost) == link.stats.loss_drops


@pytest.mark.parametrize(
    "p, r, one_minus_h",
    [(5.0, 50.0, 100.0), (5.0, 50.0, 80.0), (2.0, 25.0, 100.0)],
)
def test_gilbert_elliott_loss_and_bursts(p, r, one_minus_h):
    # Stationary P(bad) = p / (p + r); loss only in bad (1-k = 0), with probability 1-h there.
    # A loss run continues iff the chain stays bad (1 - r) and the next packet is lost there (1-h):
    # mean burst = 1 / (1 - (1 - r)(1 - h)); for 1-h = 100 % that is netem's 1/r.
    pi_bad = p / (p + r)
    loss_rate = pi_bad * one_minus_h / 100
    mean_burst = 1 / (1 - (1 - r / 100) * (one_minus_h / 100))
    # bursts make the loss count vary more than Bernoulli's: a longer run keeps the 1 pp bound a few sigma wide
    _, out = run(LinkConfig(loss_model="gemodel", ge_p=p, ge_r=r, ge_1h=one_minus_h), n=4 * N)
    lost = [not d for d in out]
    assert np.mean(lost) == pytest.approx(loss_rate, abs=0.01)
    assert np.mean(bursts(lost)) == pytest.approx(mean_burst, rel=0.10)


def test_gilbert_elliott_defaults_and_good_state_loss():
    cfg = LinkConfig(loss_model="gemodel", ge_p=10)
    assert (cfg.ge_r, cfg.ge_1h, cfg.ge_1k) == (90.0, 100.0, 0.0)  # netem: r = 100 - p
    p, r, h1, k1 = 0.05, 0.5, 0.8, 0.02
    _, out = run(LinkConfig(loss_model="gemodel", ge_p=p * 100, ge_r=r * 100, ge_1h=h1 * 100, ge_1k=k1 * 100), n=4 * N)
    pi_bad = p / (p + r)
    assert np.mean([not d for d in out]) == pytest.approx(pi_bad * h1 + (1 - pi_bad) * k1, abs=0.01)


# ---- duplication and reordering ---------------------------------------------------------------------------------

def test_duplication_rate():
    link, out = run(LinkConfig(delay=0.05, jitter=0.005, duplicate=5))
    dup = [len(d) == 2 for d in out]
    assert np.mean(dup) == pytest.approx(0.05, abs=0.01)
    assert all(len(d) in (1, 2) for d in out)
    assert all(a <= b for d in out if len(d) == 2 for a, b in [d])  # ascending
    s = link.stats
    assert s.duplicated == sum(dup)
    assert s.delivered == s.sent - s.dropped + s.duplicated


def test_duplication_with_loss_keeps_both_rates():
    link, out = run(LinkConfig(duplicate=10, duplicate_correlation=20, loss=10), n=4 * N)
    s = link.stats
    assert s.dropped / s.sent == pytest.approx(0.10, abs=0.01)
    assert s.duplicated / (s.sent - s.dropped) == pytest.approx(0.10, abs=0.01)
    assert s.delivered == s.sent - s.dropped + s.duplicated


def count_reordered(out):
    """Messages whose first delivery is earlier than that of a message sent before them."""
    latest, n = -math.inf, 0
    for d in out:
        if d:
            n += d[0] < latest
            latest = max(latest, d[0])
    return n


def test_jitter_larger_than_send_interval_reorders_unless_fifo():
    cfg = dict(delay=0.1, jitter=0.03)  # uniform +-30 ms against a 20 ms send interval
    link, out = run(LinkConfig(**cfg), n=2000)
    assert link.stats.reordered == count_reordered(out) > 100
    link, out = run(LinkConfig(**cfg, fifo=True), n=2000)
    firsts = [d[0] for d in out]
    assert link.stats.reordered == 0
    assert firsts == sorted(firsts)
    # small jitter (interval not exceeded by the spread) never reorders even without fifo
    link, _ = run(LinkConfig(delay=0.1, jitter=0.009), n=2000)
    assert link.stats.reordered == 0


def test_netem_reorder_sends_some_at_once():
    _, out = run(LinkConfig(delay=0.1, reorder=25), n=4 * N)
    immediate = np.mean([d[0] == k * DT for k, d in enumerate(out)])
    assert immediate == pytest.approx(0.25, abs=0.01)
    # gap 5: four packets delayed, then each one goes at once with probability 1/4 -> 1 in 4 + 4 = 8 packets.
    link, out = run(LinkConfig(delay=0.1, reorder=25, gap=5), n=4 * N)
    immediate = [d[0] == k * DT for k, d in enumerate(out)]
    assert np.mean(immediate) == pytest.approx(1 / 8, abs=0.01)
    assert min(np.diff(np.flatnonzero(immediate))) >= 5
    assert link.stats.reordered > 0


# ---- rate and queue ---------------------------------------------------------------------------------------------

def test_rate_serialisation_time_below_send_interval():
    _, out = run(LinkConfig(delay=0.03, rate=100_000), n=200, nbytes=100)  # 800 bits -> 8 ms
    assert all(d == [pytest.approx(k * DT + 0.03 + 0.008)] for k, d in enumerate(out))


def test_rate_queue_spacing_and_limit():
    # 100 bytes + 25 overhead at 20 kbit/s = 50 ms per message, sent every 20 ms: the queue fills.
    link, out = run(LinkConfig(rate=20_000, overhead=25, limit=10), n=500)
    times = [d[0] for d in out if d]
    assert np.diff(times) == pytest.approx(np.full(len(times) - 1, 0.05))
    assert times[0] == pytest.approx(0.05)
    assert link.stats.queue_drops == link.stats.dropped > 0
    # accepted = what the link drains in the run, plus the queue it ends with
    assert len(times) == pytest.approx(500 * DT / 0.05 + 10, abs=2)


def test_queue_limit_with_pure_delay():
    # 1 s of delay at 50 Hz keeps 50 messages in flight; a 10-message limit lets 10 through per second.
    link, out = run(LinkConfig(delay=1.0, limit=10), n=500)
    accepted = [k for k, d in enumerate(out) if d]
    assert accepted[:12] == list(range(10)) + [50, 51]
    assert len(accepted) == 100
    assert link.stats.queue_drops == 400


# ---- outages ----------------------------------------------------------------------------------------------------

def test_outage_delivers_nothing_and_loses_what_is_sent_into_it():
    link, out = run(LinkConfig(delay=0.05, jitter=0.01, outages=[(1.0, 2.0), (5.0, 5.5)]), n=500)
    times = [t for d in out for t in d]
    assert not any(1.0 <= t < 2.0 or 5.0 <= t < 5.5 for t in times)
    sent_in = [k for k in range(500) if 1.0 <= k * DT < 2.0]
    assert all(out[k] == [] for k in sent_in)
    assert all(out[k] for k in range(500) if k * DT < 0.94 or 2.0 <= k * DT < 4.94 or k * DT >= 5.5)
    assert link.stats.outage_drops == link.stats.dropped


# ---- determinism, API, stats ------------------------------------------------------------------------------------

FULL = LinkConfig(
    delay=0.08, jitter=0.03, delay_correlation=20, distribution="paretonormal", loss=5, loss_correlation=30,
    duplicate=3, reorder=5, gap=3, rate=200_000, limit=50, outages=[(3.0, 3.2)],
)


def test_same_seed_same_output_different_seed_differs():
    _, a = run(FULL, seed=7, n=2000)
    _, b = run(FULL, seed=7, n=2000)
    _, c = run(FULL, seed=8, n=2000)
    assert a == b
    assert a != c


def test_send_time_must_not_go_back_and_nbytes_valid():
    link = Link(LinkConfig(), np.random.default_rng(0))
    link.send(1.0)
    link.send(1.0)
    with pytest.raises(ValueError, match="non-decreasing"):
        link.send(0.5)
    with pytest.raises(ValueError, match="nbytes"):
        link.send(2.0, -1)
    with pytest.raises(TypeError):
        Link(LinkConfig(), 42)


def test_stats_dict_is_a_link_stats_payload():
    link, out = run(FULL, n=2000)
    d = link.stats_dict()
    msg = LinkStats(direction="up", stamp_ns=0, seq=0, **d)
    s = link.stats
    assert msg.sent == 2000
    assert msg.delivered == sum(len(x) for x in out) == s.sent - s.dropped + s.duplicated
    assert msg.dropped == sum(not x for x in out)
    assert msg.duplicated == sum(len(x) == 2 for x in out) > 0
    assert msg.reordered == count_reordered(out) > 0
    assert sum(msg.hist_counts) == msg.delivered
    assert len(msg.hist_counts) == len(msg.hist_edges_s) == len(HIST_EDGES_S)
    delays = [t - k * DT for k, x in enumerate(out) for t in x]
    assert msg.mean_delay_s == pytest.approx(np.mean(delays))
    assert Link(LinkConfig(), np.random.default_rng(0)).stats_dict()["mean_delay_s"] == 0.0


def test_histogram_bins():
    last = len(HIST_EDGES_S) - 1
    for delay, expected_bin in [(0.0, 0), (0.02, 2), (0.03, 2), (2.0, last), (5.0, last)]:
        link = Link(LinkConfig(delay=delay), np.random.default_rng(0))
        link.send(0.0)
        assert link.stats.hist_counts[expected_bin] == 1, delay  # bins are [e_i, e_i+1), the last one open


# ---- config -----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"delay": -0.1}, "delay"),
        ({"jitter": -1}, "jitter"),
        ({"delay": float("nan")}, "delay"),
        ({"delay": "10ms"}, "delay"),
        ({"loss": 101}, "loss"),
        ({"loss": -1}, "loss"),
        ({"delay_correlation": 150}, "delay_correlation"),
        ({"duplicate": 100.5}, "duplicate"),
        ({"reorder": 10}, "reorder"),  # without delay, as tc
        ({"delay": 0.1, "reorder": 10, "fifo": True}, "fifo"),
        ({"distribution": "gamma"}, "distribution"),
        ({"loss_model": "markov"}, "loss_model"),
        ({"loss_model": "gemodel", "ge_p": 120}, "ge_p"),
        ({"loss_model": "gemodel", "ge_p": 1, "ge_1h": -5}, "ge_1h"),
        ({"loss_model": "gemodel", "loss": 5}, "loss"),
        ({"ge_p": 5}, "ge_p"),
        ({"rate": -1}, "rate"),
        ({"limit": 0}, "limit"),
        ({"limit": 10.5}, "limit"),
        ({"gap": -1}, "gap"),
        ({"overhead": -4}, "overhead"),
        ({"fifo": "yes"}, "fifo"),
        ({"outages": [(2.0, 1.0)]}, "outages"),
        ({"outages": [(1.0, 1.0)]}, "outages"),
        ({"outages": [(1.0,)]}, "outages"),
    ],
)
def test_bad_config_names_field_and_value(kwargs, field):
    with pytest.raises(ValueError) as err:
        LinkConfig(**kwargs)
    msg = str(err.value)
    value = tuple(kwargs["outages"][0]) if field == "outages" else kwargs[field]
    assert field in msg and repr(value) in msg, msg


def test_from_dict_rejects_unknown_keys_and_round_trips():
    with pytest.raises(ValueError, match="'lose'"):
        LinkConfig.from_dict({"delay": 0.1, "lose": 5})
    cfg = LinkConfig.from_dict({"delay": 0.1, "jitter": 0.02, "outages": [[1.0, 2.0]], "loss_model": "gemodel",
                                "ge_p": 3})
    assert cfg.outages == ((1.0, 2.0),)
    assert cfg.ge_r == 97.0
    assert LinkConfig.from_dict(cfg.to_dict()) == cfg
    assert LinkConfig.from_dict(FULL.to_dict()) == FULL
    hash(cfg)  # frozen, usable as a key


def test_link_pair_common_and_per_direction_keys():
    pair = LinkPair.from_dict({"delay": 0.1, "loss": 2, "up": {"loss": 5}, "down": {"jitter": 0.01}})
    assert pair.up == LinkConfig(delay=0.1, loss=5)
    assert pair.down == LinkConfig(delay=0.1, loss=2, jitter=0.01)
    assert LinkPair.from_dict(pair.to_dict()) == pair
    assert LinkPair.from_dict({}) == LinkPair()
    with pytest.raises(ValueError, match="down.*'bogus'"):
        LinkPair.from_dict({"down": {"bogus": 1}})
    with pytest.raises(ValueError, match="up.*loss"):
        LinkPair.from_dict({"up": {"loss": 200}})


# ---- visibility rule --------------------------------------------------------------------------------------------

def test_visible_tick():
    # zero delay still costs one tick
    assert visible_tick(0.0, 0.0, DT) == 1
    assert visible_tick(5 * DT, 5 * DT, DT) == 6
    # a delivery exactly on a tick boundary is seen on that tick, despite float rounding
    assert visible_tick(0.5 + 1.0, 0.5, DT) == 75
    assert visible_tick(0.1 + 0.2, 0.0, DT) == 15
    # otherwise the next tick after delivery
    assert visible_tick(0.031, 0.0, DT) == 2
    # sent between ticks, delivered at once: the next tick
    assert visible_tick(0.03, 0.03, DT) == 2


def test_visible_tick_of_link_output():
    link = Link(LinkConfig(), np.random.default_rng(0))
    ticks = [visible_tick(link.send(k * DT)[0], k * DT, DT) for k in range(100)]
    assert ticks == [k + 1 for k in range(100)]
    link = Link(LinkConfig(delay=0.06), np.random.default_rng(0))
    ticks = [visible_tick(link.send(k * DT)[0], k * DT, DT) for k in range(100)]
    assert ticks == [k + 3 for k in range(100)]
