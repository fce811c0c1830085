"""Settings: defaults, then a TOML file, then environment variables, then --set overrides."""
import pytest
from pydantic import ValidationError

from shared.runtime.config import GridConfig, Settings, load_settings


def test_defaults_match_the_design():
    s = Settings()
    assert s.workcell == "wc0"
    assert (s.grid.n, s.grid.m, s.grid.cell) == (5, 10, 0.08)
    assert s.zenoh.mode == "client" and s.zenoh.connect_endpoints == ["tcp/127.0.0.1:7447"]


def test_file_then_env_then_command_line(tmp_path, monkeypatch):
    cfg = tmp_path / "c.toml"
    cfg.write_text('workcell = "filecell"\n[grid]\nn = 7\nm = 12\n')
    monkeypatch.setenv("HANDOVER_GRID__M", "20")
    s = load_settings(["--config", str(cfg), "--set", "grid.n=10", "--set", "planner.mode=reactive"])
    assert s.workcell == "filecell"  # from the file
    assert s.grid.m == 20  # env beats file
    assert s.grid.n == 10  # command line beats both
    assert s.planner.mode == "reactive"


def test_invalid_values_are_rejected_with_the_field_named():
    with pytest.raises(ValidationError, match="grid.n"):
        load_settings(["--set", "grid.n=0"])
    with pytest.raises(ValidationError, match="workcell"):
        Settings(workcell="bad/name")
    with pytest.raises(ValueError, match="section.field=value"):
        load_settings(["--set", "nonsense"])


def test_grid_cells_and_points_agree_for_any_grid_size():
    for n, m in [(5, 10), (10, 20)]:
        g = GridConfig(n=n, m=m)
        for i in range(n):
            for j in range(m):
                assert g.cell_of(*g.cell_center(i, j)) == (i, j)
        assert g.cell_of(g.x0 - 0.01, 0.0) is None


def test_a_config_file_on_the_command_line_does_not_leak_into_later_settings(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('workcell = "elsewhere"\n')
    assert load_settings(["--config", str(cfg)]).workcell == "elsewhere"
    assert Settings().workcell == "wc0"
