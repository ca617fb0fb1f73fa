import numpy as np
import pytest

from ciphernav.sim.frames import FrameStack, depth_to_uint8


def test_depth_scaling_clips_and_maps_far_to_255():
    d = np.array([[0.0, 10.0, 20.0, 35.0]])
    np.testing.assert_array_equal(depth_to_uint8(d, 20.0), [[0, 128, 255, 255]])


def test_frame_of_wrong_shape_is_refused():
    stack = FrameStack(3, 4, 4)
    with pytest.raises(ValueError, match="shape"):
        stack.reset(np.zeros((4, 5), np.uint8))
