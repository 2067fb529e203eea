"""Every label version of kradar-format.md §4, its quirks, and clear errors."""
from __future__ import annotations

import pytest

from stages.kradar.errors import LabelError
from stages.kradar.labels import VERSIONS, format_label, parse_label

INDICES = {"tesseract": "00123", "os2-64": "00121", "cam-front": "00124", "os1-128": "00122",
           "cam-lrr": "00123"}
OBJECTS = [{"class": "Sedan", "x": 6.8138, "y": -6.6875, "z": -0.5, "heading_deg": 0.5104,
            "l": 4.8562, "w": 2.2992, "h": 2.22, "track_id": 7},
           {"class": "Bus or Truck", "x": 30.25, "y": 3.5, "z": 0.4, "heading_deg": 181.0,
            "l": 10.0, "w": 2.5, "h": 3.2, "track_id": 9, "new": True}]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("two_d", [False, True])
def test_every_version_round_trips(tmp_path, version, two_d):
    path = tmp_path / "00123_00121.txt"
    path.write_text(format_label(INDICES, "1643292946.710046076", OBJECTS, version=version,
                                 two_d_lines=two_d))
    label = parse_label(path)
    assert label.indices == INDICES and label.timestamp == "1643292946.710046076"
    assert [o.cls for o in label.objects] == ["Sedan", "Bus or Truck"]
    sedan = label.objects[0]
    assert (sedan.x, sedan.y, sedan.heading_deg) == (6.8138, -6.6875, 0.5104)
    assert sedan.half_l == pytest.approx(2.4281) and sedan.half_h == pytest.approx(1.11)
    if version == "v2.0-oneline":
        assert "timestamp=1643292946.710046076*, 7, Sedan" in path.read_text().splitlines()[0]
        assert sedan.line == 1


def test_real_v1_line_and_v21_avail(tmp_path):
    path = tmp_path / "00033_00001.txt"
    path.write_text("* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)="
                    "00033_00001_00034_00002_00033"
                    ", timestamp=1643292946.710046076\n"
                    "*, 0, 0, Sedan, 6.813800000000006, -6.687499999999999, -0.5, "
                    "0.5104000000000002, 2.4281, 1.1495999999999997, 1.11\n"
                    "# 2D box, 3, 4, 5\n"
                    "*, L1, 4, Pedestrian, 10.0, 1.0, 0.0, 90.0, 0.3, 0.3, 0.85\n")
    label = parse_label(path)
    assert [o.cls for o in label.objects] == ["Sedan", "Pedestrian"]
    assert label.objects[0].x == 6.813800000000006
    assert label.objects[1].avail == "L1" and label.objects[1].line == 4


def test_unknown_class_names_file_and_line(tmp_path):
    path = tmp_path / "00001_00001.txt"
    text = format_label(INDICES, "1.0", OBJECTS).replace("Bus or Truck", "Tram")
    path.write_text(text)
    with pytest.raises(LabelError) as err:
        parse_label(path)
    assert err.value.line == 3 and "unknown class 'Tram'" in str(err.value)
    assert str(err.value).startswith(f"{path}:3:")


@pytest.mark.parametrize("text, fragment, line", [
    ("", "empty label file", 1),
    ("hello\n", "not a K-RADAR label header", 1),
    ("* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)=00001_00001_00001_00001_00001, "
     "timestamp=1.0\n*, 0, Sedan, 1, 2\n", "5 fields", 2),
    ("* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)=00001_00001_00001_00001_00001, "
     "timestamp=1.0\n*, 0, 0, Sedan, 1, two, 3, 0, 1, 1, 1\n", "non-numeric", 2),
    ("* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)=00001_00001_00001_00001_00001, "
     "timestamp=1.0\nSedan 1 2 3\n", "starting with '*,'", 2),
])
def test_malformed(tmp_path, text, fragment, line):
    path = tmp_path / "x.txt"
    path.write_text(text)
    with pytest.raises(LabelError) as err:
        parse_label(path)
    assert fragment in err.value.reason and err.value.line == line
