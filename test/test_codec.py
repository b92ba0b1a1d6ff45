"""Tests of cd_core.ros.codec: numpy arrays to and from std_msgs/Float64MultiArray."""

import array
import math
import os
from pathlib import Path
import subprocess
import sys

from cd_core.ros.codec import CodecError, finite_or_raise, from_msg, nonfinite_indices, to_msg
import numpy as np
import pytest
from std_msgs.msg import _float64_multi_array, _multi_array_dimension, _multi_array_layout
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

ROOT = Path(__file__).resolve().parent.parent


def _dims(msg: Float64MultiArray) -> list:
    return [(d.label, d.size, d.stride) for d in msg.layout.dim]


def test_vector_round_trip_and_layout():
    """Round-trip a 650-lane profile; the layout is ('sensor', 650, 650), offset 0."""
    x = np.linspace(-1.0, 1.0, 650)
    msg = to_msg(x)
    assert _dims(msg) == [('sensor', 650, 650)]
    assert msg.layout.data_offset == 0
    assert isinstance(msg.data, array.array) and msg.data.typecode == 'd'
    y = from_msg(msg, 650, label='sensor', what='profile')
    assert y.dtype == np.float64 and y.shape == (650,)
    np.testing.assert_array_equal(y, x)


def test_vector_labels():
    """Use a given label, as a string or a one-element tuple."""
    assert _dims(to_msg(np.zeros(130), 'actuator')) == [('actuator', 130, 130)]
    assert _dims(to_msg(np.zeros(130), ('actuator',))) == [('actuator', 130, 130)]


def test_matrix_round_trip_row_major():
    """Round-trip a 2-D array with ('row', 'col') dims and row-major strides."""
    x = np.arange(12.0).reshape(3, 4)
    msg = to_msg(x)
    assert _dims(msg) == [('row', 3, 12), ('col', 4, 4)]
    assert list(msg.data) == list(range(12))
    np.testing.assert_array_equal(from_msg(msg, (3, 4)), x)
    np.testing.assert_array_equal(from_msg(msg, (3, None), label=('row', 'col')), x)


def test_matrix_fortran_order_input_is_sent_row_major():
    """Send a column-major input in row-major order."""
    x = np.asfortranarray(np.arange(6.0).reshape(2, 3))
    assert list(to_msg(x).data) == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_to_msg_copies():
    """Return a message that does not follow later changes of the source array."""
    x = np.ones(5)
    msg = to_msg(x)
    x[:] = 7.0
    assert list(msg.data) == [1.0] * 5


def test_to_msg_refuses_3d_and_wrong_labels():
    """Refuse a 3-D array and a label count that does not match."""
    with pytest.raises(CodecError, match='1-D or 2-D'):
        to_msg(np.zeros((2, 2, 2)))
    with pytest.raises(CodecError, match='labels'):
        to_msg(np.zeros((2, 2)), ('row',))


def test_empty_layout_is_a_flat_vector():
    """Accept an empty layout as a flat vector, as `ros2 topic pub` sends."""
    msg = Float64MultiArray(data=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(from_msg(msg, 3, label='actuator'), [1.0, 2.0, 3.0])


def test_empty_layout_refused_for_a_matrix():
    """Refuse a flat message where a 2-D array is expected, saying it needs a layout."""
    msg = Float64MultiArray(data=[1.0] * 6)
    with pytest.raises(CodecError, match='needs layout.dim'):
        from_msg(msg, (2, 3))


def test_wrong_length_message_names_the_sizes():
    """Say how many values came and how many were expected."""
    with pytest.raises(CodecError, match='^profile has 129 values, expected 650$'):
        from_msg(to_msg(np.zeros(129)), 650, what='profile')
    with pytest.raises(CodecError, match=r'shape \(3, 4\), expected \(3, 5\)'):
        from_msg(to_msg(np.zeros((3, 4))), (3, 5))
    with pytest.raises(CodecError, match='is 1-D'):
        from_msg(to_msg(np.zeros(4)), (2, 2))


def test_every_form_of_the_expected_shape_reads_a_dense_vector():
    """
    Read a dense vector (what to_msg sends) alike for 650, (650,), (None,) and no shape.

    A shape of another size or rank is refused (reference: the layout rules in the module
    docstring).
    """
    x = np.linspace(0.0, 1.0, 650)
    msg = to_msg(x)
    for shape in (650, np.int64(650), (650,), [None], None):
        np.testing.assert_array_equal(from_msg(msg, shape), x)
        view = from_msg(msg, shape, copy=False)
        assert not view.flags.writeable and np.shares_memory(view, np.frombuffer(msg.data))
    for shape, reason in (((651,), 'has 650 values, expected 651'), ((650, None), 'is 1-D'),
                          (649, 'has 650 values, expected 649')):
        with pytest.raises(CodecError, match=reason):
            from_msg(msg, shape)


def test_inconsistent_layouts_are_refused():
    """Refuse layouts that disagree with the data length or with row-major strides."""
    msg = to_msg(np.zeros(5))
    msg.layout.dim[0].size = 6
    msg.layout.dim[0].stride = 6
    with pytest.raises(CodecError, match='5 values after data_offset 0, its layout describes 6'):
        from_msg(msg)
    msg = to_msg(np.zeros(5))
    msg.layout.dim[0].stride = 4
    with pytest.raises(CodecError, match='stride 4 < size 5'):
        from_msg(msg)
    msg = to_msg(np.zeros((2, 3)))
    msg.layout.dim[0].stride = 7
    with pytest.raises(CodecError, match='row-major'):
        from_msg(msg)
    msg = to_msg(np.zeros((2, 3)))
    msg.layout.dim.append(MultiArrayDimension(label='x', size=1, stride=1))
    with pytest.raises(CodecError, match='3-D'):
        from_msg(msg)


def test_label_mismatch_is_refused():
    """Refuse a message whose dimension label is not the expected one."""
    with pytest.raises(CodecError, match="labels \\('sensor',\\), expected \\('actuator',\\)"):
        from_msg(to_msg(np.zeros(3)), 3, label='actuator')


def test_data_offset_is_honoured():
    """Skip data_offset leading values, and refuse an offset beyond the data."""
    msg = Float64MultiArray(data=[9.0, 9.0, 1.0, 2.0, 3.0])
    msg.layout.data_offset = 2
    msg.layout.dim = [MultiArrayDimension(label='sensor', size=3, stride=3)]
    np.testing.assert_array_equal(from_msg(msg, 3), [1.0, 2.0, 3.0])
    msg.layout.dim = []
    np.testing.assert_array_equal(from_msg(msg), [1.0, 2.0, 3.0])
    msg.layout.data_offset = 6
    with pytest.raises(CodecError, match='data_offset 6 beyond'):
        from_msg(msg)


def test_padded_rows_are_read():
    """Read a 2 x 2 matrix whose rows are padded to 3 values (row stride 3)."""
    msg = Float64MultiArray(data=[1.0, 2.0, -1.0, 3.0, 4.0, -1.0])
    msg.layout.dim = [MultiArrayDimension(label='row', size=2, stride=6),
                      MultiArrayDimension(label='col', size=2, stride=3)]
    np.testing.assert_array_equal(from_msg(msg, (2, 2)), [[1.0, 2.0], [3.0, 4.0]])


def test_zero_size_arrays():
    """Round-trip empty vectors and an r x 0 matrix."""
    assert from_msg(to_msg(np.zeros(0)), 0).shape == (0,)
    assert from_msg(to_msg(np.zeros((3, 0))), (3, 0)).shape == (3, 0)


def test_copy_and_view():
    """Return a writable copy by default, a read-only view into msg.data on request."""
    msg = to_msg(np.arange(4.0))
    copied = from_msg(msg)
    copied[0] = 100.0
    assert msg.data[0] == 0.0
    view = from_msg(msg, copy=False)
    assert not view.flags.writeable
    msg.data[1] = 5.0
    assert view[1] == 5.0


def test_nan_passes_from_msg_and_is_flagged_separately():
    """Let NaN through from_msg; finite_or_raise and nonfinite_indices flag it."""
    x = np.array([0.0, math.nan, 1.0, math.inf])
    y = from_msg(to_msg(x), 4)
    np.testing.assert_array_equal(np.isnan(y), [False, True, False, False])
    np.testing.assert_array_equal(nonfinite_indices(y), [1, 3])
    with pytest.raises(CodecError, match=r'setpoints has 2 non-finite value\(s\) .* 1, 3$'):
        finite_or_raise(y, 'setpoints')
    assert finite_or_raise(np.ones(3)) is not None


def test_finite_or_raise_lists_a_few_indices():
    """List at most five bad indices, then '...'."""
    with pytest.raises(CodecError, match=r'10 non-finite .* 0, 1, 2, 3, 4, \.\.\.$'):
        finite_or_raise(np.full(10, math.nan))


def test_check_fields_in_process(monkeypatch):
    """Build and read messages with the rosidl field checks on, as ROS_PYTHON_CHECK_FIELDS=1."""
    for module in (_float64_multi_array, _multi_array_dimension, _multi_array_layout):
        monkeypatch.setattr(module, 'ros_python_check_fields', '1')
    assert Float64MultiArray()._check_fields
    x = np.array([[1.0, math.nan], [math.inf, -2.0]])
    y = from_msg(to_msg(x), (2, 2))
    np.testing.assert_array_equal(np.isfinite(y), np.isfinite(x))
    np.testing.assert_array_equal(y[np.isfinite(y)], x[np.isfinite(x)])


def test_check_fields_in_a_fresh_interpreter():
    """Run a round trip in a process started with ROS_PYTHON_CHECK_FIELDS=1."""
    code = ('import numpy as np\n'
            'from cd_core.ros.codec import from_msg, to_msg\n'
            'm = to_msg(np.arange(650.0))\n'
            'assert m._check_fields\n'
            'assert (from_msg(m, 650) == np.arange(650.0)).all()\n'
            'print("ok")\n')
    env = dict(os.environ, ROS_PYTHON_CHECK_FIELDS='1')
    done = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == 'ok'
