"""
The one converter between numpy arrays and ``std_msgs/Float64MultiArray``.

Every node of the package goes through :func:`to_msg` and :func:`from_msg`, so that the layout
of a profile or a matrix on the wire is the same everywhere:

- 1-D, n values: ``layout.dim = [(label, n, n)]`` (default label ``sensor``);
- 2-D, r x c, row-major: ``layout.dim = [('row', r, r * c), ('col', c, c)]``;
- ``layout.data_offset = 0``.

:func:`from_msg` reads any consistent row-major layout (including padded strides and a
non-zero ``data_offset``, which it honours) and a message with an empty layout as a flat
vector, as plain publishers such as ``ros2 topic pub`` send. It does not judge the values:
NaN means 'missing lane' to the controller but 'bad input' to the plant, so finiteness is
checked separately with :func:`finite_or_raise` or :func:`nonfinite_indices`.

Filling ``msg.data`` from an ``array.array('d', bytes)`` costs about a microsecond for 650
values and passes ``ROS_PYTHON_CHECK_FIELDS=1``; ``x.tolist()`` costs 30 times more.
Nothing here creates a node.
"""

import array
from typing import Optional, Sequence, Tuple, Union

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

__all__ = ['CodecError', 'finite_or_raise', 'from_msg', 'nonfinite_indices', 'to_msg']

ShapeSpec = Union[int, Sequence[Optional[int]]]

#: Most indices an error message lists before it says '...'.
_MAX_LISTED = 5


class CodecError(ValueError):
    """A message whose layout or size does not fit what the receiver expects, with the reason."""


def to_msg(values: np.ndarray,
           labels: Optional[Union[str, Sequence[str]]] = None) -> Float64MultiArray:
    """
    Return a Float64MultiArray holding a 1-D or 2-D array.

    Parameters
    ----------
    values : array_like
        A vector (n,) or a matrix (r, c); converted to float64, matrices row-major.
    labels : str or sequence of str, optional
        One label per dimension; default ``('sensor',)`` for a vector and ``('row', 'col')``
        for a matrix. A single string is taken as the label of a vector.

    Returns
    -------
    std_msgs.msg.Float64MultiArray
        The message, with dense row-major strides and ``data_offset`` 0. It owns its data:
        later changes of ``values`` do not reach it.

    Raises
    ------
    CodecError
        When ``values`` is not 1-D or 2-D, or the labels do not match its dimensions.

    """
    x = np.ascontiguousarray(values, dtype=np.float64)
    if x.ndim not in (1, 2):
        raise CodecError(f'to_msg takes a 1-D or 2-D array, got shape {x.shape}')
    if labels is None:
        labels = ('sensor',) if x.ndim == 1 else ('row', 'col')
    elif isinstance(labels, str):
        labels = (labels,)
    labels = tuple(labels)
    if len(labels) != x.ndim:
        raise CodecError(f'{len(labels)} labels {labels} for a {x.ndim}-D array')
    msg = Float64MultiArray()
    if x.ndim == 1:
        msg.layout.dim = [MultiArrayDimension(label=labels[0], size=x.shape[0],
                                              stride=x.shape[0])]
    else:
        rows, cols = x.shape
        msg.layout.dim = [MultiArrayDimension(label=labels[0], size=rows, stride=rows * cols),
                          MultiArrayDimension(label=labels[1], size=cols, stride=cols)]
    msg.layout.data_offset = 0
    msg.data = array.array('d', x.tobytes())
    return msg


def _normalize_shape(expected_shape: ShapeSpec) -> Tuple[Optional[int], ...]:
    if isinstance(expected_shape, (int, np.integer)):
        return (int(expected_shape),)
    return tuple(None if s is None else int(s) for s in expected_shape)


def _shape_text(shape: Sequence[Optional[int]]) -> str:
    return '(' + ', '.join('any' if s is None else str(s) for s in shape) + ')'


def _layout_view(data: np.ndarray, msg: Float64MultiArray, what: str) -> np.ndarray:
    """Return a view of the values that the message's layout describes."""
    dims = list(msg.layout.dim)
    offset = int(msg.layout.data_offset)
    if offset > data.size:
        raise CodecError(f'{what} has data_offset {offset} beyond its {data.size} values')
    if not dims:
        return data[offset:]
    if len(dims) > 2:
        raise CodecError(f'{what} has a {len(dims)}-D layout; only 1-D and 2-D are read')
    sizes = [int(d.size) for d in dims]
    strides = [int(d.stride) for d in dims]
    if strides[-1] < sizes[-1]:
        raise CodecError(f"{what} layout dim[{len(dims) - 1}] '{dims[-1].label}' has stride "
                         f'{strides[-1]} < size {sizes[-1]}')
    if len(dims) == 2 and strides[0] != sizes[0] * strides[1]:
        raise CodecError(f"{what} layout dim[0] '{dims[0].label}' has stride {strides[0]}, "
                         f'expected size x dim[1].stride = {sizes[0]} x {strides[1]} = '
                         f'{sizes[0] * strides[1]} (row-major)')
    if data.size - offset != strides[0]:
        described = ' x '.join(f"{d.label or '?'}={d.size}" for d in dims)
        raise CodecError(f'{what} has {data.size - offset} values after data_offset {offset}, '
                         f'its layout describes {strides[0]} ({described})')
    block = data[offset:offset + strides[0]]
    if len(dims) == 1:
        return block[:sizes[0]]
    if strides[1] == 0:
        return block.reshape(sizes[0], 0)
    return block.reshape(sizes[0], strides[1])[:, :sizes[1]]


def from_msg(msg: Float64MultiArray, expected_shape: Optional[ShapeSpec] = None,
             label: Optional[Union[str, Sequence[str]]] = None, what: str = 'message',
             copy: bool = True) -> np.ndarray:
    """
    Return the array a Float64MultiArray holds, after checking its layout.

    Parameters
    ----------
    msg : std_msgs.msg.Float64MultiArray
        The message. An empty layout means a flat vector of all values after ``data_offset``.
    expected_shape : int or sequence of (int or None), optional
        Required shape; ``None`` entries accept any size, e.g. ``(650, None)``.
    label : str or sequence of str, optional
        Required dimension label(s), checked only when the message has a layout.
    what : str
        Name of the data in error messages, e.g. ``'profile'``.
    copy : bool
        True (default): return a new writable array that the caller may change freely.
        False: return a read-only view into ``msg.data`` (no copy; it follows later writes
        to ``msg.data``, and while it lives ``msg.data`` cannot be resized).

    Returns
    -------
    numpy.ndarray
        float64, shape as the layout says (1-D for an empty layout). Values are not checked;
        NaN and Inf come through (see :func:`finite_or_raise`).

    Raises
    ------
    CodecError
        When the layout is inconsistent with the data, or the shape or labels differ from
        the expected ones; the message says which and by how much.

    """
    data = np.frombuffer(msg.data, dtype=np.float64) if isinstance(msg.data, array.array) \
        else np.asarray(msg.data, dtype=np.float64)
    values = _layout_view(data, msg, what)
    if label is not None and msg.layout.dim:
        wanted = (label,) if isinstance(label, str) else tuple(label)
        got = tuple(d.label for d in msg.layout.dim)
        if got[:len(wanted)] != wanted:
            raise CodecError(f'{what} has dimension labels {got}, expected {wanted}')
    if expected_shape is not None:
        shape = _normalize_shape(expected_shape)
        if len(shape) != values.ndim:
            if len(shape) > 1 and not msg.layout.dim:
                raise CodecError(f'{what} has {values.size} values and no layout; a '
                                 f'{len(shape)}-D array {_shape_text(shape)} needs '
                                 'layout.dim')
            raise CodecError(f'{what} is {values.ndim}-D {values.shape}, expected '
                             f'{len(shape)}-D {_shape_text(shape)}')
        if any(s is not None and s != v for s, v in zip(shape, values.shape)):
            if values.ndim == 1:
                raise CodecError(f'{what} has {values.size} values, expected {shape[0]}')
            raise CodecError(f'{what} has shape {values.shape}, expected {_shape_text(shape)}')
    if copy:
        return np.array(values, dtype=np.float64, copy=True)
    view = values.view()
    view.setflags(write=False)
    return view


def nonfinite_indices(values: np.ndarray) -> np.ndarray:
    """Return the flat indices of the NaN and Inf entries of an array (empty if all finite)."""
    return np.flatnonzero(~np.isfinite(np.asarray(values, dtype=np.float64)))


def finite_or_raise(values: np.ndarray, what: str = 'message') -> np.ndarray:
    """
    Return the array unchanged if every value is finite.

    Parameters
    ----------
    values : numpy.ndarray
        Array to check (as returned by :func:`from_msg`).
    what : str
        Name of the data in the error message.

    Raises
    ------
    CodecError
        When any value is NaN or Inf; the message counts them and lists the first indices.

    """
    bad = nonfinite_indices(values)
    if bad.size:
        listed = ', '.join(str(int(i)) for i in bad[:_MAX_LISTED])
        more = ', ...' if bad.size > _MAX_LISTED else ''
        raise CodecError(f'{what} has {bad.size} non-finite value(s) (NaN/Inf) at index '
                         f'{listed}{more}')
    return values
