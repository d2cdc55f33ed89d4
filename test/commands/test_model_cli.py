"""``uav-harvest model info``."""
from __future__ import annotations

import json

from support.cli import run_cli


def test_info_json_has_the_papers_parameter_count(capsys):
    code, out, _ = run_cli(capsys, "model", "info", "--map", "manhattan32", "--json")
    assert code == 0
    info = json.loads(out)
    assert info["parameters"] == 1_175_302
    assert set(info["mflops"]) == {"none", "centered", "global_local"}
    assert info["paper_mflops"] == {"none": 15.0, "centered": 80.0, "global_local": 7.7}
    # Centering multiplies the cost; the global-local split brings it below the uncentered map.
    assert info["mflops"]["centered"] > info["mflops"]["none"] > info["mflops"]["global_local"]


def test_info_table_on_urban50(capsys):
    code, out, _ = run_cli(capsys, "model", "info", "--map", "urban50")
    assert code == 0
    assert "978,694" in out and "centering + global-local" in out and "FlopCounterMode" in out


def test_unknown_map_is_one_line_error(capsys):
    code, out, err = run_cli(capsys, "model", "info", "--map", "nowhere")
    assert code == 2 and out == ""
    assert err.startswith("uav-harvest: error: ") and "nowhere" in err and "Traceback" not in err
