"""keep_freed_memory tunes glibc once and is harmless to call again; arrays still work after it."""
import ctypes.util
import platform

import numpy as np
import pytest

from tracker_lite.nn.alloc import keep_freed_memory


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc" or not ctypes.util.find_library("c"),
                    reason="mallopt is glibc's")
def test_glibc_takes_the_settings_and_a_second_call_is_a_no_op():
    assert keep_freed_memory() is True
    assert keep_freed_memory() is True
    a = np.ones((512, 1024))                      # 4 MB: now from the heap rather than a fresh mmap
    b = a * 2.0
    del a
    assert float(b.sum()) == 2.0 * 512 * 1024
