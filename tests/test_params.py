"""Declared stage parameters: every field carries its doc, unit and range; `terrainforge params`
prints them as comments and reads back as the defaults; a bad config fails with one line."""

import dataclasses

import pytest
from typer.testing import CliRunner

from cli import terrainforge_app
from terrainforge import paramspec
from terrainforge.commands import params_toml
from terrainforge.params import ParamsError, PipelineParams, check_ranges
from terrainforge.stages.contact import ContactParams
from terrainforge.stages.objects import ObjectParams

runner = CliRunner()


def stage_params():
    defaults = PipelineParams()
    return [(f.name, getattr(defaults, f.name)) for f in dataclasses.fields(defaults)]


def test_every_stage_parameter_is_declared_with_a_doc():
    for stage, values in stage_params():
        for f in dataclasses.fields(values):
            spec = paramspec.spec_of(f)
            assert spec is not None, f"{stage}.{f.name} is not declared with paramspec.param"
            assert len(spec.doc) > 10, f"{stage}.{f.name} has no doc"


def test_an_undeclared_field_is_a_bug_not_a_silent_pass():
    @dataclasses.dataclass(frozen=True)
    class Loose:
        width: float = 0.1

    with pytest.raises(TypeError, match="Loose.width is not declared"):
        check_ranges("loose", Loose())


def test_params_output_comments_every_parameter_and_loads_back_as_the_defaults(tmp_path):
    text = params_toml()
    lines = text.splitlines()
    assignments = [i for i, line in enumerate(lines) if " = " in line and not line.startswith("#")]
    assert len(assignments) == sum(len(dataclasses.fields(v)) for _, v in stage_params())
    assert all(lines[i - 1].startswith("# ") for i in assignments)
    polyorder = lines.index("polyorder = 2")
    assert lines[polyorder - 1].startswith("# polynomial order") and lines[polyorder - 1].endswith("([0, 5])")
    assert lines[lines.index("spacing = 0.03") - 1].endswith("(m; (0, 0.2])")
    path = tmp_path / "params.toml"
    path.write_text(text)
    assert PipelineParams.from_toml(path) == PipelineParams()
    result = runner.invoke(terrainforge_app, ["params"])
    assert result.exit_code == 0 and result.stdout == text


def test_a_tuple_of_numbers_is_checked_item_by_item():
    with pytest.raises(ParamsError, match=r"penetration.probe_depths must be in \(0, inf\), got -0.1"):
        PipelineParams.from_dict({"penetration": {"probe_depths": [0.02, -0.1]}})
    with pytest.raises(ParamsError, match="categorize.seat_height"):
        PipelineParams.from_dict({"categorize": {"seat_height": [0.25, 8.0]}})


def test_polyorder_must_be_below_the_window_in_samples():
    ContactParams(smoothing_window=0.14, polyorder=5)          # 7 samples at 50 Hz
    with pytest.raises(ValueError, match="polyorder must be less than smoothing_window"):
        ContactParams(smoothing_window=0.06, polyorder=3)      # 3 samples
    with pytest.raises(ValueError, match="attach_tol"):
        ObjectParams(attach_tol=0.0)


@pytest.mark.parametrize("table,name", [
    ("[contact]\nsmoothing_window = -0.14\n", "contact.smoothing_window"),
    ("[contact]\ndecel_window = -0.2\n", "contact.decel_window"),
    ("[floor]\nband = nan\n", "floor.band"),
    ("[contact]\nsmoothing_window = nan\n", "contact.smoothing_window"),
    ("[replay]\nspacing = 0\n", "replay.spacing"),
    ("[contact]\npolyorder = 50\n", "contact.polyorder"),
    ("[cluster]\nnormal_cos = 1.5\n", "cluster.normal_cos"),
    ("[fit]\nmerge_fill = -0.1\n", "fit.merge_fill"),
])
def test_a_bad_config_fails_on_the_command_line_with_one_line(tmp_path, table, name):
    config = tmp_path / "bad.toml"
    config.write_text(table)
    corpus = tmp_path / "c"
    corpus.mkdir()
    result = runner.invoke(terrainforge_app, ["annotate", str(corpus), "--out", str(tmp_path / "o.parquet"),
                                              "--config", str(config), "--quiet"])
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    message = [line for line in result.output.splitlines() if line.strip()]
    assert len(message) == 1 and name in message[0] and "bad.toml" in message[0], result.output


def test_a_link_group_naming_no_contact_link_is_refused():
    with pytest.raises(ParamsError, match=r"hands.hand_links must be one of .*got 'hnad'"):
        PipelineParams.from_dict({"hands": {"hand_links": ["hnad", "forearm"]}})
    ok = PipelineParams.from_dict({"hands": {"hand_links": ["left_hand", "forearm"]}})
    assert ok.hands.hand_links == ("left_hand", "forearm")


def test_the_link_names_groups_may_hold_are_the_replayed_contact_links():
    from terrainforge.links import CONTACT_LINK_NAMES
    from terrainforge.stages.replay import CONTACT_LINKS
    assert set(CONTACT_LINKS.values()) == set(CONTACT_LINK_NAMES)
