"""Profiles: bundled files, overrides, errors, TOML round trip, PrusaSlicer .ini import."""

from __future__ import annotations

import tomllib

import pytest

from gcodegen.profile import (
    SCHEMA,
    all_keys,
    convert_prusaslicer_template,
    list_profiles,
    load_profile,
    read_prusaslicer_ini,
    toml_literal,
)
from holeopt.errors import UserError

PRINTERS = ("prusa_mk3s", "ender3", "voron24_300")
MATERIALS = ("pla", "petg")


def test_bundled_profiles_are_listed():
    found = list_profiles()
    assert set(PRINTERS) <= set(found["printers"])
    assert set(MATERIALS) <= set(found["materials"])


@pytest.mark.parametrize("printer", PRINTERS)
@pytest.mark.parametrize("material", MATERIALS)
def test_every_bundled_combination_loads(printer, material):
    prof = load_profile(printer, material)
    flat = prof.to_flat_dict()
    assert set(flat) == set(all_keys())
    assert prof.printer.nozzle_diameter == 0.4
    assert prof.printer.filament_diameter == 1.75
    assert prof.material.name == material.upper()


def test_bundled_printer_facts():
    mk3 = load_profile("prusa_mk3s", "pla")
    assert mk3.printer.bed_size == (250.0, 210.0) and mk3.printer.max_height == 210.0
    assert mk3.printer.flavor == "marlin2"
    ender = load_profile("ender3", "pla")
    assert ender.printer.bed_size == (220.0, 220.0) and ender.printer.max_height == 250.0
    assert ender.printer.flavor in ("marlin", "marlin2")
    voron = load_profile("voron24_300", "petg")
    assert voron.printer.bed_size == (300.0, 300.0) and voron.printer.max_height == 300.0
    assert voron.printer.flavor == "klipper"
    assert voron.material.first_layer_temperature == 235.0


def test_access_styles_and_immutability():
    prof = load_profile("prusa_mk3s", "pla")
    assert prof.speeds.travel == prof["speeds"]["travel"] == prof.get("speeds.travel")
    assert prof.get("speeds.nope", None) is None
    with pytest.raises(AttributeError):
        prof.speeds.travel = 1.0
    with pytest.raises(AttributeError):
        prof.nosuchsection


def test_profiles_pickle():
    import pickle

    prof = load_profile("voron24_300", "petg", ["speeds.travel=200"])
    back = pickle.loads(pickle.dumps(prof))
    assert back.to_flat_dict() == prof.to_flat_dict() and back.sources == prof.sources
    assert back.speeds.travel == 200.0


def test_overrides_are_typed_toml_literals():
    prof = load_profile(
        "ender3",
        "pla",
        [
            "speeds.perimeter=33",
            "printer.bed_size=[235, 235]",
            "printer.relative_e=true",
            'material.name="PLA+"',
            "printer.flavor=marlin2",  # bare word for a text setting
            "perimeters=4",  # bare key that only one section has
        ],
    )
    assert prof.speeds.perimeter == 33.0 and isinstance(prof.speeds.perimeter, float)
    assert prof.printer.bed_size == (235.0, 235.0)
    assert prof.printer.relative_e is True
    assert prof.material.name == "PLA+"
    assert prof.printer.flavor == "marlin2"
    assert prof.print.perimeters == 4
    assert any("--set speeds.perimeter=33" == s for s in prof.sources)
    later = prof.with_overrides(["speeds.perimeter=20"])
    assert later.speeds.perimeter == 20.0 and prof.speeds.perimeter == 33.0


def test_unknown_key_names_it_and_suggests():
    with pytest.raises(UserError) as err:
        load_profile("prusa_mk3s", "pla", ["speeds.perimter=40"])
    msg = str(err.value)
    assert "speeds.perimter" in msg and "speeds.perimeter" in msg
    with pytest.raises(UserError, match="unknown setting"):
        load_profile("prusa_mk3s", "pla", ["nosuch.key=1"])
    with pytest.raises(UserError, match="several sections"):
        load_profile("prusa_mk3s", "pla", ["name=x"])
    with pytest.raises(UserError, match="section.key=value"):
        load_profile("prusa_mk3s", "pla", ["just-a-word"])


@pytest.mark.parametrize(
    "override, fragment",
    [
        ('speeds.travel="fast"', "speeds.travel must be a number"),
        ("speeds.travel=fast", "cannot read"),
        ("printer.bed_size=[1]", "list of 2 numbers"),
        ("printer.relative_e=1", "true or false"),
        ("print.perimeters=2.5", "whole number"),
        ("speeds.travel=-5", "speeds.travel must be at least 1 and at most 10000 mm/s"),
        ("speeds.travel=1e12", "speeds.travel must be at least 1 and at most 10000 mm/s"),
        ("speeds.travel=9000", "faster than the printer allows: at most 282.843 mm/s"),
        ("retraction.speed=200", "at most 120 mm/s (limits.max_feedrate E)"),
        ("speeds.perimeter=0.001", "at least 1"),
        ("material.temperature=999", "material.temperature must be at least 0 and at most 320 °C"),
        ("material.first_layer_bed_temperature=200", "at most 130 °C"),
        ("printer.filament_diameter=1e-6", "printer.filament_diameter must be at least 1 and at most 3.5 mm"),
        ("retraction.length=1e9", "retraction.length must be at least 0 and at most 20 mm"),
        ("printer.first_layer_height=0.35", "at most 0.8 × printer.nozzle_diameter"),
        ("print.extrusion_width=0.001", "print.extrusion_width must be at least 0.05"),
        ("print.extrusion_width=0.15", "print.extrusion_width (0.15) must be between 0.25 and 1.2 mm"),
        ('printer.name="MK3S\\nM104 S999"', "printer.name contains a line break (U+000A)"),
        ('material.name="PLA\u2028G1 Z-5"', "material.name contains a line break (U+2028)"),
        ("cooling.fan_speed=150", "between 0 and 100"),
        ("printer.flavor=marlim", "one of marlin2"),
        ("limits.jerk=[1, 2, 3]", "list of 4 numbers"),
    ],
)
def test_bad_values_are_user_errors(override, fragment):
    with pytest.raises(UserError) as err:
        load_profile("prusa_mk3s", "pla", [override])
    assert fragment in str(err.value)


def test_inconsistent_layer_heights():
    with pytest.raises(UserError, match="min_layer_height"):
        load_profile("prusa_mk3s", "pla", ["printer.min_layer_height=0.3"])
    with pytest.raises(UserError, match="nozzle"):
        load_profile("prusa_mk3s", "pla", ["printer.max_layer_height=0.5"])


def test_unknown_profile_name_lists_available():
    with pytest.raises(UserError) as err:
        load_profile("prusa_mk4", "pla")
    assert "prusa_mk3s" in str(err.value) and "ender3" in str(err.value)
    with pytest.raises(UserError) as err:
        load_profile("ender3", "nylon")
    assert "pla" in str(err.value) and "petg" in str(err.value)
    with pytest.raises(UserError, match="not found"):
        load_profile("/no/such/printer.toml", "pla")


def test_profile_files_by_path_and_their_errors(tmp_path):
    good = tmp_path / "mine.toml"
    good.write_text('[printer]\nname = "Mine"\nbed_size = [100, 120]\n[speeds]\nperimeter = 30\n')
    prof = load_profile(good, "pla")
    assert prof.printer.name == "Mine" and prof.printer.bed_size == (100.0, 120.0)
    assert prof.speeds.perimeter == 30.0
    assert prof.speeds.travel == SCHEMA["speeds"]["travel"][1]  # untouched keys keep the defaults

    broken = tmp_path / "broken.toml"
    broken.write_text("[printer\nname = 1\n")
    with pytest.raises(UserError, match="not valid TOML"):
        load_profile(broken, "pla")
    badsec = tmp_path / "badsec.toml"
    badsec.write_text("[printr]\nname = 'x'\n")
    with pytest.raises(UserError) as err:
        load_profile(badsec, "pla")
    assert "[printr]" in str(err.value) and "printer" in str(err.value)
    badkey = tmp_path / "badkey.toml"
    badkey.write_text("[printer]\nnozle_diameter = 0.4\n")
    with pytest.raises(UserError) as err:
        load_profile(badkey, "pla")
    assert str(badkey) in str(err.value) and "printer.nozzle_diameter" in str(err.value)


def test_as_toml_round_trips(tmp_path):
    prof = load_profile("voron24_300", "petg", ['printer.start_gcode="M117 it\'s \\"quoted\\" \\\\ done\\nG28\'\'\'"'])
    assert prof.printer.start_gcode == "M117 it's \"quoted\" \\ done\nG28\'\'\'"
    text = prof.as_toml()
    parsed = tomllib.loads(text)
    assert parsed["printer"]["start_gcode"] == prof.printer.start_gcode
    dump = tmp_path / "dump.toml"
    dump.write_text(text)
    again = load_profile(dump, dump)
    assert again.to_flat_dict() == prof.to_flat_dict()


def test_toml_literal_footer_values_parse_back():
    prof = load_profile("prusa_mk3s", "pla")
    for key, value in prof.to_flat_dict().items():
        back = tomllib.loads(f"v = {toml_literal(value)}")["v"]
        assert (tuple(back) if isinstance(back, list) else back) == value, key
    assert toml_literal(-0.0) == "0.0"


PRUSA_INI = r"""# generated by PrusaSlicer 2.6.1+linux-x64-GTK3 on 2024-01-01 at 12:00:00 UTC
avoid_crossing_perimeters = 0
bed_shape = 0x-3,250x-3,250x210,0x210
bed_temperature = 90
bottom_solid_layers = 4
bottom_solid_min_thickness = 0.5
bridge_speed = 30
brim_width = 2
cooling = 1
deretract_speed = 25
disable_fan_first_layers = 3
external_perimeter_speed = 50%
external_perimeters_first = 0
extrusion_multiplier = 0.95
extrusion_width = 0.45
fan_always_on = 1
filament_cost = 30
filament_density = 1.27
filament_diameter = 1.75
filament_settings_id = "Prusament PETG"
filament_type = PETG
fill_density = 20%
fill_angle = 30
fill_pattern = gyroid
first_layer_bed_temperature = 85
first_layer_extrusion_width = 100%
first_layer_height = 0.2
first_layer_speed = 50%
first_layer_temperature = 240
gcode_flavor = marlin2
infill_speed = 200
layer_height = 0.15
machine_limits_usage = emit_to_gcode
machine_max_acceleration_e = 5000,5000
machine_max_acceleration_extruding = 1250,1250
machine_max_acceleration_retracting = 1250,1250
machine_max_acceleration_travel = 1500,1250
machine_max_acceleration_x = 1000,960
machine_max_acceleration_y = 1000,960
machine_max_acceleration_z = 200,200
machine_max_feedrate_e = 120,120
machine_max_feedrate_x = 200,100
machine_max_feedrate_y = 200,100
machine_max_feedrate_z = 12,12
machine_max_jerk_e = 4.5,4.5
machine_max_jerk_x = 8,8
machine_max_jerk_y = 8,8
machine_max_jerk_z = 0.4,0.4
machine_min_extruding_rate = 0,0
machine_min_travel_rate = 0,0
max_fan_speed = 50
max_layer_height = 0.25
max_print_height = 210
min_fan_speed = 30
min_layer_height = 0.07
min_print_speed = 15
nozzle_diameter = 0.4
perimeter_speed = 45
perimeters = 3
printer_model = MK3S
printer_settings_id = Original Prusa i3 MK3S & MK3S+
retract_before_travel = 1
retract_layer_change = 1
retract_length = 0.8
retract_lift = 0.2
retract_speed = 35
seam_position = aligned
skirt_distance = 2
skirts = 1
slowdown_below_layer_time = 20
solid_infill_speed = 50%
start_gcode = M862.3 P "[printer_model]" ; printer model check\nM104 S[first_layer_temperature] ; set extruder temp\nM140 S[first_layer_bed_temperature] ; set bed temp\nM190 S{first_layer_bed_temperature[0]} ; wait for bed temp\nM109 S{first_layer_temperature[initial_extruder]} ; wait for extruder temp\nG28 W ; home all without mesh bed level
end_gcode = G1 Z{max_layer_z} F720\nM104 S0 ; turn off temperature\nM84 ; disable motors
support_material = 0
support_material_speed = 50
temperature = 250
top_solid_infill_speed = 50%
top_solid_layers = 5
top_solid_min_thickness = 0.7
travel_speed = 180
travel_speed_z = 0
use_relative_e_distances = 1
"""


def test_read_prusaslicer_ini_maps_onto_the_schema(tmp_path):
    ini = tmp_path / "mk3s_petg.ini"
    ini.write_text(PRUSA_INI)
    m = read_prusaslicer_ini(ini)
    assert m["printer"]["bed_size"] == [250.0, 213.0]
    assert m["printer"]["origin"] == [0.0, -3.0]
    assert m["printer"]["nozzle_diameter"] == 0.4
    assert m["printer"]["flavor"] == "marlin2"
    assert m["printer"]["relative_e"] is True
    assert m["printer"]["name"] == "Original Prusa i3 MK3S & MK3S+"
    start = m["printer"]["start_gcode"]
    assert "\n" in start and "\\n" not in start
    # the .ini's own printer_model, as PrusaSlicer writes it (the firmware's model check wants "MK3S", not the preset name)
    assert 'M862.3 P "{"MK3S"}"' in start
    assert "M190 S{first_layer_bed_temperature}" in start
    assert "M109 S{first_layer_temperature}" in start
    assert m["limits"]["max_feedrate"] == [200.0, 200.0, 12.0, 120.0]  # normal mode of "normal,stealth"
    assert m["limits"]["travel_acceleration"] == 1500.0
    assert m["limits"]["jerk"] == [8.0, 8.0, 0.4, 4.5]
    assert m["limits"]["emit_limits"] is True
    s = m["speeds"]
    assert s["perimeter"] == 45.0 and s["external_perimeter"] == pytest.approx(22.5)
    assert s["internal_infill"] == 200.0 and s["solid_infill"] == pytest.approx(100.0)
    assert s["top_solid_infill"] == pytest.approx(50.0) and s["first_layer"] == pytest.approx(22.5)
    assert s["support"] == 50.0 and s["skirt"] == 50.0 and s["travel"] == 180.0 and s["bridge"] == 30.0
    assert "z" in s and s["z"] == 12.0  # travel_speed_z = 0 -> the Z feedrate limit
    assert m["retraction"] == {
        "length": 0.8,
        "speed": 35.0,
        "deretract_speed": 25.0,
        "z_hop": 0.2,
        "min_travel": 1.0,
        "retract_on_layer_change": True,
        "combing": False,  # avoid_crossing_perimeters = 0: travels go straight and retract, as in PrusaSlicer
    }
    # fan_always_on: min_fan_speed between long layers, max_fan_speed at the slow-down layer time
    assert m["cooling"] == {"fan_speed": 50.0, "min_fan_speed": 30.0, "disable_fan_first_layers": 3, "min_layer_time": 20.0,
                            "min_print_speed": 15.0}
    p = m["print"]
    assert p["perimeters"] == 3 and p["infill_density"] == 20.0 and p["infill_pattern"] == "gyroid"
    assert p["infill_angle"] == 30.0
    assert p["top_thickness"] == pytest.approx(0.75)  # max(0.7, 5 layers × 0.15)
    assert p["bottom_thickness"] == pytest.approx(0.6)
    assert p["first_layer_width"] == pytest.approx(0.4) and p["extrusion_width"] == 0.45
    assert p["extrusion_multiplier"] == 0.95 and p["skirt_loops"] == 1 and p["brim_width"] == 2.0
    assert p["support"] == "none"
    mat = m["material"]
    assert mat["name"] == "Prusament PETG"
    assert (mat["temperature"], mat["first_layer_temperature"]) == (250.0, 240.0)
    assert (mat["bed_temperature"], mat["first_layer_bed_temperature"]) == (90.0, 85.0)
    assert mat["density"] == 1.27 and mat["cost"] == 30.0


@pytest.mark.parametrize("detour, expected", [("5", 5.0), ("0", 0.0), ("50%", None)])
def test_prusaslicer_avoid_crossing_perimeters_maps_onto_combing(tmp_path, detour, expected):
    ini = tmp_path / "config.ini"
    ini.write_text(f"avoid_crossing_perimeters = 1\navoid_crossing_perimeters_max_detour = {detour}\n")
    r = read_prusaslicer_ini(ini)["retraction"]
    assert r["combing"] is True
    # a detour cap in mm is taken over; a percentage of the straight travel has no equivalent, the cap stays off
    assert r.get("combing_max_detour") == expected
    prof = load_profile("prusa_mk3s", "pla", prusaslicer_ini=ini)
    assert prof.retraction.combing_max_detour == (expected or 0.0)


def test_load_profile_with_prusaslicer_ini_then_overrides(tmp_path):
    ini = tmp_path / "config.ini"
    ini.write_text(PRUSA_INI)
    prof = load_profile("ender3", "pla", ["speeds.travel=120"], prusaslicer_ini=ini)
    assert prof.printer.bed_size == (250.0, 213.0)  # the ini replaces the printer file
    assert prof.material.temperature == 250.0
    assert prof.speeds.travel == 120.0  # overrides come last
    assert str(ini) in prof.sources


def test_prusaslicer_ini_errors(tmp_path):
    ini = tmp_path / "bad.ini"
    ini.write_text("gcode_flavor = makerware\n")
    with pytest.raises(UserError, match="makerware"):
        read_prusaslicer_ini(ini)
    ini.write_text("perimeter_speed = fast\n")
    with pytest.raises(UserError, match="perimeter_speed"):
        read_prusaslicer_ini(ini)
    with pytest.raises(UserError, match="missing.ini: no such file"):
        read_prusaslicer_ini(tmp_path / "missing.ini")
    ini.write_text("[print:0.2mm]\nperimeters = 2\n[print:0.1mm]\nperimeters = 3\n")
    with pytest.raises(UserError, match="bundle"):
        read_prusaslicer_ini(ini)


def test_prusaslicer_gcode_footer_is_readable(tmp_path):
    footer = tmp_path / "print.gcode"
    footer.write_text("G1 X1\n; prusaslicer_config = begin\n; nozzle_diameter = 0.6\n; fill_density = 15%\n; prusaslicer_config = end\n")
    m = read_prusaslicer_ini(footer)
    assert m["printer"]["nozzle_diameter"] == 0.6 and m["print"]["infill_density"] == 15.0


def test_placeholder_conversion_keeps_macros_in_our_names():
    text = "M104 S[first_layer_temperature_0]\n{if max_layer_z < max_print_height}G1 Z{max_print_height}{endif}\nG1 Y[unknown_thing]"
    out = convert_prusaslicer_template(text)
    assert "M104 S{first_layer_temperature}" in out
    assert "{if max_layer_z < max_height}G1 Z{max_height}{endif}" in out
    assert "[unknown_thing]" in out  # not a PrusaSlicer name: text
    with pytest.raises(UserError, match="uses print_settings_id, which is neither"):
        convert_prusaslicer_template("{if print_settings_id=~/.*QUALITY.*/}x{endif}", {}, "t")
    out = convert_prusaslicer_template('{if print_settings_id=~/.*QUALITY.*/}M907{endif} P"[printer_model]" Z{z_offset}',
                                       {"print_settings_id": "0.15mm QUALITY @MK3", "printer_model": "MK3S", "z_offset": "0"})
    assert out == '{if "0.15mm QUALITY @MK3"=~/.*QUALITY.*/}M907{endif} P"{"MK3S"}" Z{0}'


