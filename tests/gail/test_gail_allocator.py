import platform

import pytest

from pipeline.gail.allocator import retain_freed_memory


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_retain_freed_memory_is_applied_on_glibc():
    assert retain_freed_memory() is True
