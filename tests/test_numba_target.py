"""`supply_env.maths._compiled.target`: 512-bit vectors only where the CPU has them and the user chose nothing.

Each case runs in a fresh interpreter: numba's target is fixed once per process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import llvmlite.binding as llvm
import pytest

PROBE = """
import json, sys
{before}
import supply_env.maths._compiled.loops
from numba.core import config
from supply_env.maths._compiled import target as _numba_target
print(json.dumps({{"enabled": _numba_target.prefers_512_bit_vectors(), "features": config.CPU_FEATURES}}))
"""

HAS_AVX512 = bool(llvm.get_host_cpu_features().get("avx512f", False))


def _probe(before: str = "", **env: str) -> dict:
    environ = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU") and k != "SUPPLY_ENV_WIDE_VECTORS"}
    environ.update(env)
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(before=before)],
        env=environ,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not HAS_AVX512, reason="this CPU has no AVX-512: the setting never applies")
def test_avx512_host_gets_the_host_features_without_the_256_bit_preference():
    got = _probe()
    assert got["enabled"]
    host = llvm.get_host_cpu_features().flatten()
    assert got["features"] == host + ",-prefer-256-bit"


def test_the_opt_out_and_the_users_own_choice_are_left_alone():
    assert not _probe(SUPPLY_ENV_WIDE_VECTORS="0")["enabled"]
    chosen = _probe(NUMBA_CPU_FEATURES="+sse2")
    assert not chosen["enabled"] and chosen["features"] == "+sse2"


def test_no_change_once_numba_has_compiled_something():
    before = "import numba\nnumba.njit(lambda x: x + 1)(1)"
    got = _probe(before=before)
    assert not got["enabled"] and got["features"] is None


@pytest.mark.skipif(HAS_AVX512, reason="this CPU has AVX-512")
def test_no_avx512_no_change():
    got = _probe()
    assert not got["enabled"] and got["features"] is None
