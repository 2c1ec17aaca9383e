"""scripts/search_gains.py, the walking controller's gain search, on a tiny budget."""

from __future__ import annotations

import json

from bipedsym.control.walking import WalkGains
from scripts import search_gains


def test_gain_search_keeps_the_best_gains_it_found(tmp_path, capsys):
    out = tmp_path / "gains.json"
    search_gains.main(["--seeds", "100", "--duration", "0.2", "--minutes", "0.01", "--workers", "1",
                       "--out", str(out)])
    printed = capsys.readouterr().out
    assert printed.startswith("start") and "done" in printed
    found = WalkGains.from_mapping(json.loads(out.read_text()))  # the best so far, loadable as gains
    assert set(found.as_dict()) == set(WalkGains().as_dict())
    assert all(getattr(found, k) == getattr(WalkGains(), k) for k in search_gains.FIXED)  # never searched
