"""Area configurations: membership, derived tie lines, and errors for inconsistent files."""
import pytest

from area_controller.areas import AreaConfigError, areas_from_dict, load_areas


def test_two_areas(ps70):
    ar = load_areas("paper70-2areas", ps70)
    a1, a2 = ar["A1"], ar["A2"]
    assert a1.generators == [10, 11, 12, 13, 14, 15, 16] and a2.generators == list(range(1, 10))
    assert a1.inputs[-1] == "tcsc_1" and len(a1.inputs) == 8 and len(a2.inputs) == 9
    assert {t.name for t in a1.ties} == {"70-2", "9-8", "1-27"}
    assert {t.name for t in a2.ties} == {"2-70", "8-9", "27-1"}
    assert set(a1.buses) | set(a2.buses) == set(int(b) for b in ps70.case.bus_numbers)
    assert a1.neighbours == ["A2"]


def test_five_areas(ps70):
    ar = load_areas("paper70-5areas", ps70)
    assert ar.names == ["NETS", "NYPS", "G14", "G15", "G16"]
    assert {t.name for t in ar["G15"].ties} == {"42-52", "42-41"}
    assert sorted(ar["NYPS"].neighbours) == ["G14", "G16", "NETS"]


NETS = [2, 3, 4, 5, 6, 7, 8] + list(range(10, 30)) + list(range(53, 62))
BASE = {"area": [{"name": "X", "generators": list(range(1, 10)), "buses": NETS},
                 {"name": "Y", "generators": list(range(10, 17)), "buses": "rest"}]}


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d["area"][1]["generators"].append(3), "generator 3 is also in area X"),
    (lambda d: d["area"][1]["generators"].remove(16), r"generators \[16\] belong to no area"),
    (lambda d: d["area"][0].update(buses=[999]), "unknown bus 999"),
    (lambda d: d["area"][0].update(buses="rest"), "only one area may take the 'rest'"),
    (lambda d: d["area"][1].update(name="X"), "duplicate area name"),
    (lambda d: d["area"][1].update(devices=["tcsc_9"]), "unknown device input 'tcsc_9'"),
    (lambda d: d["area"][1].update(colour="red"), "unknown keys colour"),
    (lambda d: d["area"][0].update(buses=NETS[:-1]), r"buses \[61\] belong to no area|generator 9's bus 61"),
    (lambda d: d["area"][1].update(external_groups=[[1, 2]]), "external_groups must hold every generator"),
])
def test_bad_configs(ps70, mutate, match):
    import copy

    d = copy.deepcopy(BASE)
    mutate(d)
    with pytest.raises(AreaConfigError, match=match):
        areas_from_dict(d, ps70)


def test_generator_bus_must_be_in_its_area(ps70):
    d = {"area": [{"name": "X", "generators": list(range(1, 10)), "buses": "rest"},
                  {"name": "Y", "generators": list(range(10, 17)), "buses": [62]}]}
    with pytest.raises(AreaConfigError, match="generator 11's bus 63 is in area X"):
        areas_from_dict(d, ps70)
