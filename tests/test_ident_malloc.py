"""ident keeps freed memory for the next pass (glibc): the second array of a size comes
without page faults; FLEXRIG_MALLOC=default leaves the allocator as it is."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, resource
import numpy as np
import ident, ident._malloc as m

def faults(n_bytes):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = np.ones(n_bytes // 8)  # touches every page
    after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    del x
    return after - before

faults(3 << 20)
print(json.dumps({"tuned": m._done, "second": faults(3 << 20)}))
"""


def _probe(**env) -> dict:
    full = dict(os.environ, PYTHONPATH=str(ROOT), **env)
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env=full, timeout=120, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_arrays_come_back_without_page_faults():
    tuned = _probe()
    default = _probe(FLEXRIG_MALLOC="default")
    if not tuned["tuned"]:
        pytest.skip("not glibc: mallopt is unavailable, the allocator is left alone")
    assert default["tuned"] is False
    # 3 MiB is 768 pages: glibc by default maps the second array afresh (its mmap
    # threshold has risen to the size but the heap grows into new pages); kept memory
    # is reused as it is
    assert tuned["second"] < 64
    assert default["second"] > 256
