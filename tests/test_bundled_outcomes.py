"""An honest ``trajopt list`` and units right by family (issue 24, items 3 and 4).

Every bundled problem declares in its ``[expect]`` table the verdict its default method's
run gets; each is solved here and must end as declared, a verdict short of ``reached``
must say why in its message, and every field its summary prints must have a declared unit
of its family (docs/results.md, "Units, by family")."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_cli_contract import HEAD_ON  # two vehicles swap places: solved in milliseconds

import trajopt
from trajopt.cli import comparison_table, main, summary_lines
from trajopt.core.errors import ProblemError
from trajopt.io.bundled import bundled_problems, expected
from trajopt.metrics import COMMON_UNITS, FAMILY_UNIT_FIELDS, NO_UNIT, units_for
from trajopt.metrics.sphere import has_real_radius
from trajopt.models.result import Status
from trajopt.record import summary_markdown

ROOT = Path(__file__).resolve().parent.parent
FAMILIES = ("positions", "tracking", "sphere", "attitudes")

#: Bundled problems whose default run takes more than ~2 s of the suite's budget: their
#: reached verdicts are solved with TRAJOPT_SLOW=1 (the same test runs every other problem,
#: the three that stall by design among them, in the default run).
SLOW = {"track_a61_waypoints", "track_a62_two_drone", "sphere_formation_t4",
        "att_ring_team_6", "att_4_5_6_formation_plumes", "sphere_rendezvous_leader",
        "warehouse_aisles_8"}


def _params() -> list:
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n
            for n in bundled_problems()]


# -- [expect]: declared, validated, listed ---------------------------------------------------

def test_every_bundled_problem_declares_its_expected_outcome():
    assert SLOW <= set(bundled_problems())
    for name, path in bundled_problems().items():
        p = trajopt.load(name)
        assert p.expect is not None, f"{path} has no [expect] table"
        assert p.expect == expected(path)
        assert p.expect.status in {str(s) for s in Status}
        assert p.expect.status == Status.REACHED or p.expect.why


@pytest.mark.parametrize("table,field", [
    ('[expect]\nstatus = "stuck"', "expect.status"),
    ('[expect]\nstatus = "stalled"', "expect.why"),
    ('[expect]\nstatus = "infeasible"\nwhy = "  "', "expect.why"),
    ('[expect]\nstatus = "reached"\nreason = "x"', "expect.reason"),
    ('[expect]\nstatus = 1', "expect.status"),
    ('expect = "stalled"', "expect"),
])
def test_the_loader_rejects_a_bad_expect_table(write_problem, table, field):
    head, _, rest = HEAD_ON.partition("[team]")
    text = (head + table + "\n[team]" + rest) if not table.startswith("[") else HEAD_ON + table
    f = write_problem(text + "\n")
    with pytest.raises(ProblemError) as e:
        trajopt.load(f)
    assert e.value.field == field and str(f) in str(e.value), str(e.value)
    assert main(["check", str(f)]) == 2


def test_expect_is_optional_data_that_changes_nothing(write_problem):
    plain = trajopt.load(write_problem(HEAD_ON, "plain"))
    declared = trajopt.load(write_problem(
        HEAD_ON + '[expect]\nstatus = "collided"\nwhy = "said so"\n', "declared"))
    assert plain.expect is None
    assert (declared.expect.status, declared.expect.why) == ("collided", "said so")
    a, b = trajopt.solve(plain), trajopt.solve(declared)
    assert (a.x == b.x).all() and a.summary["status"] == b.summary["status"] == "reached"


def test_list_shows_each_expected_status_and_why(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: i for i, line in enumerate(out) if not line.startswith(" ")}
    assert set(rows) == set(bundled_problems())
    for name, path in bundled_problems().items():
        e = expected(path)
        i = rows[name]
        assert out[i].split()[2] == e.status, out[i]
        if e.status != Status.REACHED:
            assert out[i + 1].strip() == f"why: {e.why}"
    short = {n: expected(p).status for n, p in bundled_problems().items()
             if expected(p).status != "reached"}
    # the thesis's own non-arrivals (issue 24), and the gusts flight that spends more than
    # its safety width (A.7): visible before anyone runs them
    assert {"att_4_5_2_avoid_same_frame": "stalled", "att_4_5_4_dynamic_avoidance": "stalled",
            "track_half_pitch_gusts": "unsafe"}.items() <= short.items()


# -- every bundled problem ends as declared, says why, prints its units ----------------------

@pytest.mark.parametrize("name", _params())
def test_bundled_problem_ends_as_declared_with_reasons_and_units(name):
    r = trajopt.solve(name)
    s, p = r.summary, r.problem
    assert s["status"] == p.expect.status, (
        f"{name}: declared [expect] status = '{p.expect.status}', the run ended "
        f"'{s['status']}' ({s['message']}); fix the planner or the file's [expect]")
    if s["status"] != Status.REACHED:
        assert s["message"], f"{name}: '{s['status']}' without a message saying why"
    units = units_for(p.family, p)
    printed = [k for k, v in s.items() if v not in (None, "")]
    undeclared = [k for k in printed if k not in units]
    assert not undeclared, f"{name}: fields without a declared unit: {undeclared}"
    lines = dict(line.split(None, 1) for line in summary_lines(s, units))
    for k in printed:
        if units[k]:
            assert lines[k].endswith(f" {units[k]}"), (k, lines[k])
    if p.family == "sphere":
        for k in FAMILY_UNIT_FIELDS:
            assert units.get(k, "rad") == "rad"
        for k in ("path_length_km", "min_separation_km"):
            if k == "min_separation_km" and p.n < 2:
                continue
            assert (s.get(k) is not None) == has_real_radius(p), (name, k)


# -- the units tables ------------------------------------------------------------------------

def test_the_sphere_family_measures_in_radians_and_km_only_on_a_real_sphere():
    u = units_for("sphere")
    assert all(u[k] == "rad" for k in ("min_clearance", "max_violation", "goal_error_max",
                                       "path_length_total", "min_pair_margin",
                                       "min_obstacle_margin"))
    assert u["min_pair_angle_deg"] == "deg"
    assert [k for k, v in u.items() if v == "km"] == ["min_separation_km", "path_length_km"]
    unit = trajopt.load("sphere_no_fly_zones")  # radius = 1 km: the thesis's unit sphere
    earth = trajopt.load("atc_frankfurt_sector")
    assert not has_real_radius(unit) and has_real_radius(earth)
    s = trajopt.solve(unit).summary
    assert s["path_length_km"] is None and s["min_separation_km"] is None
    assert s["path_length_total"] > 0


def test_every_family_declares_its_geometric_fields_and_the_common_ones_mean_one_thing():
    for family in FAMILIES:
        u = units_for(family)
        assert set(COMMON_UNITS) <= set(u)
        declared = [k for k in FAMILY_UNIT_FIELDS if k in u]
        assert {"goal_error_max", "path_length_total", "max_violation"} <= set(declared)
        # a field whose name says its unit has that unit
        for k, unit in u.items():
            for suffix, want in (("_s", "s"), ("_deg", "deg"), ("_km", "km")):
                if k.endswith(suffix):
                    assert unit == want, (family, k, unit)
    assert units_for("positions")["min_clearance"] == "m"
    assert units_for("attitudes")["goal_error_max"] == "rad"
    assert units_for("no_such_family") == COMMON_UNITS


def test_a_squared_assignment_cost_is_in_square_metres():
    from trajopt.metrics.positions import SQUARED_COST_UNIT, units

    class A:
        cost_kind = "squared"

    class P:
        assignment = A()

    assert units(P()) == {"assignment_cost": SQUARED_COST_UNIT,
                          "assignment_cost_file": SQUARED_COST_UNIT}
    assert units(object()) == {}


def test_summary_lines_and_the_compare_table_use_the_family_units():
    s = {"problem": "x", "family": "sphere", "status": "reached", "min_clearance": 0.01,
         "path_length_total": 2.0, "solve_wall_s": 1.5, "collisions": 0, "message": ""}
    lines = summary_lines(s)
    assert any(re.fullmatch(r"min_clearance\s+0\.01 rad", x) for x in lines), lines
    assert any(re.fullmatch(r"solve_wall_s\s+1\.5 s", x) for x in lines), lines
    assert any(re.fullmatch(r"collisions\s+0", x) for x in lines), lines
    header = comparison_table([dict(s, method="relax")]).splitlines()[0]
    assert "min clear (rad)" in header and "path len (rad)" in header
    assert "wall (s)" in header and "path gap (%)" in header
    header = comparison_table([dict(s, family="positions", method="relax")]).splitlines()[0]
    assert "min clear (m)" in header and "goal err (m)" in header


def test_a_recording_summary_has_a_unit_column():
    r = trajopt.solve(trajopt.load("head_on_2"))
    md = summary_markdown(r).splitlines()
    assert "| field | value | unit |" in md
    assert any(re.fullmatch(r"\| min_clearance \| [-0-9.e]+ \| m \|", x) for x in md), md
    assert any(re.fullmatch(r"\| collisions \| 0 \|  \|", x) for x in md), md


def _units_markdown() -> str:
    """The units table of docs/results.md, from the declarations."""
    tables = {f: units_for(f) for f in FAMILIES}
    fields: list[str] = []
    for f in FAMILIES:
        fields += [k for k, u in tables[f].items() if u and k not in fields]
    lines = ["| field | " + " | ".join(FAMILIES) + " |", "|---|" + "---|" * len(FAMILIES)]
    for k in fields:
        cells = [(tables[f][k] or "–") if k in tables[f] else "" for f in FAMILIES]
        lines.append(f"| `{k}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def test_the_docs_list_the_declared_units():
    doc = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    block = re.search(r"<!-- units table:[^\n]*-->\n(.*?)\n<!-- end units table -->", doc,
                      re.S)
    assert block, "docs/results.md lost its units table markers"
    want = _units_markdown()
    assert block.group(1) == want, f"docs/results.md's units table should read:\n{want}"
    assert NO_UNIT == ""
