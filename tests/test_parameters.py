"""Configuration values from ROS parameters: typed, and wrong types named (ROS-free)."""
import pytest

from loopy_loop_closer.session import LoopClosureConfig
from loopy_mapper.config import SlamConfig, load_preset
from loopy_msgs_py.presets import NAMES, coerce, preset_keys, preset_params


@pytest.mark.parametrize('value,like,want', [
    (3, 1, 3), (3.0, 1, 3), ('3', 1, 3), ('-2', 1, -2), (2, 1.0, 2.0), ('0.5', 1.0, 0.5), (True, False, True),
    ('false', True, False), ('TRUE', False, True), ('x', 'y', 'x'), (['a'], [''], ['a'])])
def test_coerce_accepts_what_means_the_same(value, like, want):
    got = coerce('k', value, like)
    assert got == want and type(got) is type(like)


@pytest.mark.parametrize('value,like', [(3.5, 1), ('3.5', 1), (True, 1), ('yes', False), (1, False), ('abc', 1.0),
                                        (3, 'y'), ('a', [''])])
def test_coerce_names_the_parameter_of_a_wrong_type(value, like):
    with pytest.raises(ValueError, match=r'parameter k: .* is not of type'):
        coerce('k', value, like)


def test_configs_reject_wrong_types_by_name():
    with pytest.raises(ValueError, match='parameter tracking_iters: 3.5'):
        SlamConfig().apply({'tracking_iters': 3.5})
    with pytest.raises(ValueError, match='parameter tracking.huber_delta'):
        SlamConfig().apply({'tracking.huber_delta': 'big'})
    with pytest.raises(ValueError, match='unknown parameter tracking.huber'):
        SlamConfig().apply({'tracking.huber': 1.0})
    with pytest.raises(ValueError, match='parameter bow_top_k'):
        LoopClosureConfig.from_params({'bow_top_k': 'many'})
    assert SlamConfig().apply({'tracking.iters': 7.0}).tracking.iters == 7


def test_every_shipped_preset_loads_and_its_keys_are_read():
    for name in NAMES:
        load_preset(name)
        LoopClosureConfig.from_params(preset_params(name))
    tracker_own = {'lockstep_model_lag', 'submap_translation_m', 'submap_rotation_deg'}
    assert preset_keys() <= SlamConfig.keys() | LoopClosureConfig.keys() | tracker_own
