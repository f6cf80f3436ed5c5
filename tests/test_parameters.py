"""Configuration values from ROS parameters: typed, and wrong types named (ROS-free)."""
import pytest

from loopy_msgs_py.presets import NAMES, coerce, preset_params
from loopy_msgs_py.slam_config import SlamConfig, load_preset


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
        SlamConfig().apply({'bow_top_k': 'many'})
    with pytest.raises(ValueError, match=r'parameter bow_top_k: 0 is outside \[1, 1000\]'):
        SlamConfig().apply({'bow_top_k': 0})
    with pytest.raises(ValueError, match='unknown parameter loop.registration.voxels'):
        SlamConfig().apply({'loop.registration.voxels': 0.1})
    assert SlamConfig().apply({'tracking.iters': 7.0}).tracking.iters == 7
    # a section field without a flat name is reached only by its dotted path; a user's override must say so
    with pytest.raises(ValueError, match='unknown parameter r_add_min'):
        load_preset('cpu', {'r_add_min': 0.01}, strict=True)
    assert load_preset('cpu', {'points.r_add_min': 0.01}, strict=True).points.r_add_min == 0.01


def test_every_shipped_preset_loads_and_its_keys_are_read():
    for name in NAMES:
        load_preset(name)
        assert set(preset_params(name)) <= SlamConfig.keys(), name


def test_one_configuration_tree_describes_every_key():
    """Each tunable of the three sessions is declared once, with a description, under one ROS name; a value
    outside its range is refused by the configuration, as the node's descriptor refuses it."""
    cfg = load_preset('cpu')
    names = cfg.names()
    assert len(names) == len(set(names)) and {'bow_top_k', 'submap_translation_m', 'lockstep_model_lag',
                                              'tracking_iters', 'tracking.huber_delta', 'fpfh_voxel_m'} <= set(names)
    for name in names:
        value, doc, lo_hi = cfg.spec(name)
        assert doc, name
        assert lo_hi is None or lo_hi[0] <= value <= lo_hi[1], name
    assert cfg.loop.top_k == 1 and cfg.submaps.translation_m == 0.3 and cfg.tracking.lockstep_model_lag == 4
    with pytest.raises(ValueError, match='outside'):
        SlamConfig().apply({'submap_rotation_deg': 270})


def test_the_configuration_reference_is_generated_from_the_tree():
    from conftest import REPO
    from loopy_msgs_py.slam_config import markdown_table
    assert (REPO / 'docs' / 'configuration.md').read_text() == markdown_table(), \
        'docs/configuration.md is stale: python -m loopy_msgs_py.slam_config > docs/configuration.md'


def test_a_device_this_machine_lacks_falls_back_to_the_cpu_with_the_reason():
    import torch
    from loopy_mapper.torch_device import resolve_device
    assert resolve_device('cpu') == ('cpu', None)
    device, error = resolve_device('tpu')
    assert device == 'cpu' and "'tpu' is not a torch device" in error
    if not torch.cuda.is_available():
        device, error = resolve_device('cuda')
        assert device == 'cpu' and 'no CUDA GPU' in error
    else:
        assert resolve_device('cuda') == ('cuda', None)
        device, error = resolve_device(f'cuda:{torch.cuda.device_count()}')
        assert device == 'cpu' and 'GPU(s)' in error
