"""The findings table of `tdyn study paper2019` (tdyn/study.py, docs/model.md section 7): its rows, that
each verdict follows from the numbers by its rule, and findings.csv; on hand-built results, no solve."""

import csv
import json
import tomllib

import pytest

from conftest import ROOT, reference_vehicle
from tdyn import study

DATA = ROOT / "data" / "paper2019"
PUB = study.published(DATA)
MACHINE = next(iter(study.VARIANTS))
FRONT, REAR = study.T


def point(front, rear, drift=None):
    row = {FRONT: front, REAR: rear, "windup_power_W": 0.0, "vehicle_speed_mps": 1.57}
    if drift is not None:
        row["lateral_deviation_per_100m_m"] = drift
    return row


def reproducing():
    """A results table in which every evaluated finding holds: the seed study's numbers."""
    t = {"straight": point(1000.0, 1000.0), "block rear": point(1340.0, 700.0), "block front": point(1290.0, 760.0)}
    for a in study.LOR:
        t[study.lor_label(a)] = point(388.0 + (a - 3) * 323.0, 1684.0 - (a - 3) * 327.5)
    for a in study.LAR:
        t[study.lar_label(a)] = point(1000.0, 1000.0, 0.2 * (a - 5) ** 3)
    for R, fws, ws4 in zip(study.RADII_M, (600.0, 100.0, -400.0), (950.0, 900.0, 850.0)):
        t[study.circle_label("fws", R)] = point(fws, 1500.0)
        t[study.circle_label("4ws", R)] = point(ws4, 1100.0)
    t[study.START_UP] = {"steady_front_Nm": 1200.0, "direct_peak_ratio": 3.8, "procedure_peak_ratio": 1.19}
    return {MACHINE: t}


def verdicts(results):
    return {r["id"]: r["reproduced"] for r in study.findings(results, PUB, DATA)}


def test_one_row_per_finding_in_file_order_with_published_numbers():
    ids = [f["id"] for f in tomllib.loads((DATA / "findings.toml").read_text())["finding"]]
    rows = study.findings(reproducing(), PUB, DATA)
    assert [r["id"] for r in rows] == ids
    assert all(tuple(r) == study.FINDINGS_COLUMNS for r in rows)
    by_id = {r["id"]: r for r in rows}
    assert "388 -> 1680" in by_id["lor-front-rises"]["published"]
    assert "1684 -> 374" in by_id["lor-front-rises"]["published"]
    assert "about 1350 N m" in by_id["block-rear-raises-front"]["published"]
    assert "about 50 N m less" in by_id["block-rear-raises-front"]["published"]
    assert "+50" in by_id["block-rear-raises-front"]["model"]


def test_every_evaluated_finding_holds_on_the_seed_numbers():
    assert set(verdicts(reproducing()).values()) == {"yes"}


def test_the_startup_finding_is_not_evaluated_without_its_rollouts():
    """A vehicle file on the speed or torque drive has no start-up rollouts: the row says why."""
    res = reproducing()
    del res[MACHINE][study.START_UP]
    v = verdicts(res)
    assert v.pop("startup-spike") == "not evaluated (the vehicle file's drive is not hydrostatic)"
    assert set(v.values()) == {"yes"}


def doctor(label, key, value):
    res = reproducing()
    res[MACHINE][label][key] = value
    return res


@pytest.mark.parametrize("finding,label,key,value", [
    ("lor-front-rises", "LoR 5:5", FRONT, 300.0),  # front not monotone
    ("lor-front-rises", "LoR 7:3", REAR, 800.0),  # rear rises at the end
    ("lor-front-rises", "LoR 7:3", FRONT, 1900.0),  # monotone, but the total moves by over 5 %
    ("lar-drift", "LaR 5:5", "lateral_deviation_per_100m_m", 0.02),  # drift at 5:5 over 1 cm
    ("lar-drift", "LaR 3:7", "lateral_deviation_per_100m_m", -0.1),  # smaller than at 4:6
    ("fws-front-dragged", "FWS R 4.7 m", FRONT, 50.0),  # not negative at 4.7 m (still falling)
    ("fws-front-dragged", "FWS R 8.8 m", FRONT, 1100.0),  # above the straight value
    ("4ws-both-drive", "4WS R 4.7 m", REAR, -10.0),  # the rear axle dragged
    ("4ws-both-drive", "4WS R 4.7 m", FRONT, 2500.0),  # a change larger than FWS's 1400 N m
    ("block-rear-raises-front", "block front", FRONT, 1345.0),  # difference under +10 N m
    ("block-rear-raises-front", "block rear", FRONT, 1450.0),  # 7 % above 1350 N m
    ("startup-spike", study.START_UP, "direct_peak_ratio", 1.9),  # the simulation's spike too small
    ("startup-spike", study.START_UP, "procedure_peak_ratio", 1.3),  # the test procedure spikes
])
def test_a_doctored_number_breaks_exactly_its_finding(finding, label, key, value):
    v = verdicts(doctor(label, key, value))
    assert v.pop(finding) == "no"
    assert set(v.values()) == {"yes"}


def test_rules_read_the_machine_variant_only():
    res = reproducing()
    res = {MACHINE: res[MACHINE], "locked axles, rigid centre": doctor("LoR 5:5", FRONT, 300.0)[MACHINE]}
    assert verdicts(res)["lor-front-rises"] == "yes"
    assert verdicts({MACHINE: res["locked axles, rigid centre"]})["lor-front-rises"] == "no"


def test_findings_csv_and_report_section_are_written(tmp_path, monkeypatch):
    """study.run with the variants' evaluation and the figures stubbed: findings.csv has the table,
    report.md opens with it, and results.json keeps its labels and the machine's variant first."""
    machine = reproducing()[MACHINE]
    startup = machine.pop(study.START_UP)
    monkeypatch.setattr(study, "evaluate", lambda params: dict(machine))
    monkeypatch.setattr(study, "startup", lambda params: startup)
    monkeypatch.setattr(study, "figures", lambda results, pub, out: [])
    results = study.run(reference_vehicle(), DATA, tmp_path, progress=lambda m: None)
    assert list(results) == list(study.VARIANTS)
    with open(tmp_path / "findings.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["id"] for r in rows] == [r["id"] for r in study.findings(results, PUB, DATA)]
    assert list(rows[0]) == list(study.FINDINGS_COLUMNS)
    assert rows[0]["reproduced"] == "yes"
    report = (tmp_path / "report.md").read_text()
    assert report.index("## findings") < report.index("## lor sweep")
    saved = json.loads((tmp_path / "results.json").read_text())
    assert list(saved) == list(study.VARIANTS) and "block rear" in saved[MACHINE] and "FWS R 8.8 m" in saved[MACHINE]
