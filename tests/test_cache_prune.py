"""The compile caches of other sources are pruned (``fcls_cli.prune_stale_caches``)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import fcls_cli

DAY = 86400.0
ROOT = Path(__file__).resolve().parents[1]


def _dir(parent, name, age_days, now):
    d = parent / name
    d.mkdir()
    (d / "kernel.nbi").write_bytes(b"x")
    os.utime(d, (now - age_days * DAY, now - age_days * DAY))
    return d


def test_only_old_digest_directories_go(tmp_path):
    now = time.time()
    current = _dir(tmp_path, "numba-" + "a" * 16, 400, now)  # in use: touched, kept
    old = _dir(tmp_path, "numba-" + "0123456789abcdef", 31, now)
    recent = _dir(tmp_path, "numba-" + "fedcba9876543210", 29, now)
    other = _dir(tmp_path, "numba-notadigest", 400, now)  # not ours by name
    upper = _dir(tmp_path, "numba-" + "A" * 16, 400, now)
    target = _dir(tmp_path, "elsewhere", 400, now)
    link = tmp_path / ("numba-" + "b" * 16)
    link.symlink_to(target)
    os.utime(link, (now - 400 * DAY,) * 2, follow_symlinks=False)

    removed = fcls_cli.prune_stale_caches(current, days=30, now=now)

    assert removed == [str(old)]
    assert not old.exists()
    for kept in (current, recent, other, upper, target, link):
        assert kept.exists() or kept.is_symlink(), kept
    assert (target / "kernel.nbi").exists()  # a link's target is never followed
    assert now - current.stat().st_mtime < 60.0  # touched: in use


def test_a_missing_parent_is_nothing_to_do(tmp_path):
    assert fcls_cli.prune_stale_caches(tmp_path / "gone" / ("numba-" + "c" * 16)) == []


def _import_with(env):
    clean = {k: v for k, v in os.environ.items()
             if k not in ("FCLS_NUMBA_CACHE_DIR", "NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    subprocess.run([sys.executable, "-c", "import fcls_cli"], check=True, cwd=ROOT,
                   env={**clean, **env}, timeout=120)


def test_the_default_cache_prunes_on_import_and_a_stated_one_does_not(tmp_path):
    now = time.time()
    base = tmp_path / "xdg" / "fcls"
    base.mkdir(parents=True)
    old = _dir(base, "numba-" + "0" * 16, 90, now)
    _import_with({"XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert not old.exists()
    assert [p.name for p in base.iterdir()] == [f"numba-{fcls_cli._source_digest()}"]

    # FCLS_NUMBA_CACHE_DIR stated: the user's own place, left as it is
    mine = tmp_path / "mine"
    mine.mkdir()
    old2 = _dir(mine, "numba-" + "1" * 16, 90, now)
    _import_with({"FCLS_NUMBA_CACHE_DIR": str(mine / ("numba-" + "2" * 16)),
                  "XDG_CACHE_HOME": str(tmp_path / "xdg2")})
    assert old2.exists()
