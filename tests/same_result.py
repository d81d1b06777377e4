"""The tests' one comparison of two run results, bit for bit."""
import numpy as np


def assert_same_result(a, b):
    """The same ending (status, message, divergence) and the same samples of every
    signal, bit for bit (NaN equal to NaN)."""
    assert (a.complete, a.status, a.error, a.diverged, a.stop_reason) == \
        (b.complete, b.status, b.error, b.diverged, b.stop_reason)
    assert list(a.data) == list(b.data) and np.array_equal(a.time, b.time)
    for k in a.data:
        assert np.array_equal(a.data[k], b.data[k], equal_nan=True), k
