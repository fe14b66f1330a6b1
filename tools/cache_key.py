"""Invalidate the book's execution cache when the package changes.

jupyter-cache keys a notebook by its cell sources only, so a change to ``pinnvs`` would
otherwise be served stale results. We hash every file under ``pinnvs/`` (and the lock) and
keep the hash (with the quick-mode setting) beside the cache; when it differs the cache is removed and every notebook runs
again.

Usage: ``python tools/cache_key.py CACHE_DIR``
"""
from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def package_hash() -> str:
    h = hashlib.sha256()
    # Quick and full mode give different results from the same cell source.
    h.update(f"PINNVS_QUICK={os.environ.get('PINNVS_QUICK', '0')}".encode())
    files = sorted(p for p in (ROOT / "pinnvs").rglob("*")
                   if p.is_file() and "__pycache__" not in p.parts)
    for p in files + [ROOT / "environment.lock"]:
        h.update(str(p.relative_to(ROOT)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def main(cache_dir: str) -> int:
    cache = Path(cache_dir)
    stamp = cache.parent / (cache.name + ".pinnvs-hash")
    new = package_hash()
    old = stamp.read_text().strip() if stamp.exists() else None
    if old != new:
        if cache.exists():
            print(f"pinnvs changed since the cached execution: clearing {cache}")
            shutil.rmtree(cache)
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(new + "\n")
    else:
        print("pinnvs unchanged: the execution cache stays valid")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
