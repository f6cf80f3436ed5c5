from types import SimpleNamespace

import pytest

from loopy_msgs_py.time_sync import ApproximateTimeSynchronizer, ExactTimeSynchronizer, match_sorted


def msg(ns, tag=''):
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=ns // 10**9, nanosec=ns % 10**9)),
                           tag=tag)


def test_exact_pairs_equal_stamps_in_any_arrival_order():
    out = []
    sync = ExactTimeSynchronizer(2, 10, lambda a, b: out.append((a.tag, b.tag)))
    sync.add(0, msg(100, 'c1'))
    sync.add(1, msg(200, 'd2'))
    sync.add(1, msg(100, 'd1'))
    sync.add(0, msg(200, 'c2'))
    assert out == [('c1', 'd1'), ('c2', 'd2')]


def test_exact_drops_unmatched_and_bounds_queue():
    out = []
    sync = ExactTimeSynchronizer(2, 2, lambda a, b: out.append(a.tag))
    for t in (1, 2, 3, 4):
        sync.add(0, msg(t, f'c{t}'))
    assert len(sync._pending) == 2 and sync.dropped == 2
    sync.add(1, msg(4))
    assert out == ['c4'] and sync.dropped == 3   # stamp 3 can no longer complete
    sync.add(1, msg(1))                          # evicted long ago: nothing
    assert out == ['c4']


def test_approximate_respects_slop():
    out = []
    sync = ApproximateTimeSynchronizer(2, 10, 0.01, lambda a, b: out.append((a.tag, b.tag)))
    sync.add(0, msg(1_000_000_000, 'c1'))
    sync.add(1, msg(1_020_000_000, 'd_far'))     # 20 ms > 10 ms slop
    assert out == []
    sync.add(1, msg(1_004_000_000, 'd1'))
    assert out == [('c1', 'd1')]
    sync.add(0, msg(1_030_000_000, 'c2'))        # d_far is 10 ms away: within slop
    assert out[-1] == ('c2', 'd_far')


def test_approximate_picks_closest_and_consumes_older():
    out = []
    sync = ApproximateTimeSynchronizer(3, 5, 0.05, lambda *m: out.append(tuple(x.tag for x in m)))
    sync.add(1, msg(960_000_000, 'a_old'))       # 40 ms before the colour frame
    sync.add(1, msg(1_010_000_000, 'a'))         # 10 ms after it: the closest
    sync.add(1, msg(1_200_000_000, 'a_next'))
    sync.add(2, msg(1_001_000_000, 'b'))
    sync.add(0, msg(1_000_000_000, 'c'))
    assert out == [('c', 'a', 'b')]
    assert [t for t, _ in sync._queues[1]] == [1_200_000_000]  # older and matched ones consumed
    assert sync._queues[0] == [] and sync._queues[2] == []
    assert sync.unmatched == [0, 1, 0]                         # a_old went without being emitted


def test_approximate_counts_what_it_drops_per_input():
    """A live input accounts for every colour frame: those the queue bound evicts and those a later match
    consumes unpaired are counted, an emitted one is not."""
    out = []
    sync = ApproximateTimeSynchronizer(2, 3, 0.01, lambda a, b: out.append(a.tag))
    for t in range(1, 7):                                      # six colour frames, no depth yet
        sync.add(0, msg(t * 100_000_000, f'c{t}'))
    assert sync.unmatched == [3, 0]                            # c1 to c3 evicted by the bound of 3
    sync.add(1, msg(500_000_000))                              # pairs c5; c4 is older and consumed unpaired
    assert out == ['c5'] and sync.unmatched == [4, 0]
    assert len(out) + sum(sync.unmatched) + len(sync._queues[0]) == 6


def test_bad_arguments():
    with pytest.raises(ValueError):
        ExactTimeSynchronizer(1, 5, print)
    with pytest.raises(ValueError):
        ApproximateTimeSynchronizer(2, 5, -1.0, print)


def test_match_sorted_is_greedy_by_gap():
    a = [0.00, 0.10, 0.20]
    b = [0.01, 0.115, 0.5]
    assert match_sorted(a, b, 0.08) == [(0, 0), (1, 1)]
    assert match_sorted(a, b, 0.001) == []
    # one b shared by two a: the closer one wins, each index used once
    assert match_sorted([0.0, 0.03], [0.02], 0.08) == [(1, 0)]
