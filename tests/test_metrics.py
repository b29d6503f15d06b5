import pytest

from alter.metrics import success_summary, wilson_interval


def test_wilson_interval_known_values():
    # 18/20: the standard Wilson 95 % interval is [0.6990, 0.9721]
    low, high = wilson_interval(18, 20)
    assert low == pytest.approx(0.69897, abs=1e-4) and high == pytest.approx(0.97213, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    low, high = wilson_interval(0, 10)
    assert high == pytest.approx(0.27753, abs=1e-4)


def test_summary_in_percent_and_bad_counts():
    summary = success_summary(70, 200)
    assert summary["rate"] == 35.0 and summary["ci95"][0] < 35.0 < summary["ci95"][1]
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_subgoal_summary_counts_parts_and_takes_medians():
    from alter.metrics import subgoal_summary

    episodes = [
        {"subgoals": {"wiped": True, "tray_home": False, "tray_error_cm": 4.0}},
        {"subgoals": {"wiped": True, "tray_home": True, "tray_error_cm": 1.0}},
        {"subgoals": {"wiped": False, "tray_home": False, "tray_error_cm": 10.0}},
        {"success": False},  # an episode journalled by an older alter has none
    ]
    summary = subgoal_summary(episodes)
    assert summary["episodes"] == 3 and summary["wiped"] == 2 and summary["tray_home"] == 1
    assert summary["tray_error_cm"] == {"median": 4.0, "mean": 5.0}
    assert subgoal_summary([{"success": True}]) == {}


def test_success_by_cap_rereads_a_long_panel_at_shorter_caps():
    from alter.metrics import success_by_cap

    episodes = [
        {"success": True, "length": 300},
        {"success": True, "length": 1100},
        {"success": False, "length": 1800},
        {"success": True, "length": 1800},
    ]
    curve = success_by_cap(episodes, [200, 300, 1200, 1800])
    assert [curve[c]["successes"] for c in (200, 300, 1200, 1800)] == [0, 1, 2, 3]
    assert all(v["trials"] == 4 for v in curve.values())
