import numpy as np
import pytest

from handsearch.hand import skeleton as sk


def test_joint_order_is_bighand():
    assert sk.JOINT_NAMES[0] == "wrist"
    assert sk.JOINT_NAMES[1:6] == tuple(f"{f}_mcp" for f in sk.FINGER_NAMES)
    assert sk.JOINT_NAMES[6:9] == ("thumb_pip", "thumb_dip", "thumb_tip")
    assert sk.JOINT_NAMES[18:21] == ("pinky_pip", "pinky_dip", "pinky_tip")


def test_layers_partition_the_joints():
    assert sk.LAYERS[0] == (0, 1, 2, 3, 4, 5)
    assert sk.LAYERS[1] == (6, 9, 12, 15, 18)
    assert sk.LAYERS[2] == (7, 10, 13, 16, 19)
    assert sk.LAYERS[3] == (8, 11, 14, 17, 20)
    assert sorted(np.concatenate(sk.LAYERS)) == list(range(21))


def test_parents_follow_the_chains():
    for chain in sk.FINGERS:
        assert sk.PARENTS[chain[0]] == 0
        for a, b in zip(chain[:-1], chain[1:]):
            assert sk.PARENTS[b] == a
            assert sk.layer_of(b) == sk.layer_of(a) + 1
    assert len(sk.BONES) == 20 and all(c == i + 1 for i, (_, c) in enumerate(sk.BONES))


def test_lookup_errors_name_the_joint():
    with pytest.raises(ValueError, match="joint id"):
        sk.layer_of(21)
    assert sk.finger_of(0) == -1 and sk.finger_of(20) == 4
