"""A patch's place on the robot: read, defaulted, checked, carried by its contact events and
converted to ROS's and iCub's contact messages."""

from __future__ import annotations

import pytest

from skinframe.config.reader import parse_layout
from skinframe.contacts import icub_skin_contact, tactile_contact
from skinframe.errors import ConfigError
from skinframe.events.bus import EventBus
from skinframe.records import ContactEvent

LAYOUT = """\
skin: g
devices:
  board1: {kind: sim, seed: 3}
loops:
  arm:
    actuator: board1
    peltier: {min_c: 5, max_c: 40}
    pump: {flow_ml_min: 100}
    controller: {kind: bangbang}
    geometry: {link: l_forearm, body_part: left_arm, normal: [0, 0, 2]}
    branches:
      - valve: 0
        geometry: {area_m2: 0.002}
        patches:
          - {name: a, sensors: {pipe: board1/ch0}, target_c: 30, geometry: {position_m: [0.1, 0, 0.03]}}
          - {name: b, sensors: {pipe: board1/ch1}, target_c: 30, geometry: {normal: [0, 3, 4], link: l_hand}}
      - valve: 1
        patches:
          - {name: c, sensors: {pipe: board1/ch2}, target_c: 30}
"""


def test_a_patch_takes_its_loops_and_branchs_geometry_under_its_own_and_normals_are_unit_vectors():
    layout = parse_layout(LAYOUT)
    a, b, c = (layout.patch(n).geometry for n in "abc")
    assert (a.link, a.position_m, a.normal, a.area_m2, a.body_part) == \
        ("l_forearm", (0.1, 0.0, 0.03), (0.0, 0.0, 1.0), 0.002, "left_arm")
    assert (b.link, b.position_m, b.normal, b.area_m2) == ("l_hand", None, (0.0, 0.6, 0.8), 0.002)
    assert (c.link, c.area_m2, c.normal) == ("l_forearm", None, (0.0, 0.0, 1.0))  # the other branch: the loop's


@pytest.mark.parametrize("old, new, where, message", [
    ("normal: [0, 0, 2]}", "normal: [0, 0, 0]}", "10:62: loops.arm.geometry.normal", "a normal must not be zero"),
    ("geometry: {position_m: [0.1, 0, 0.03]}", "geometry: {position_m: [0.1, 0.03]}",
     "15:89: loops.arm.branches[0].patches[0].geometry.position_m", "must be three numbers [x, y, z] (got 2)"),
    ("geometry: {area_m2: 0.002}", "geometry: {area_m2: 0, position_m: [1, 2, 3]}",
     "13:29: loops.arm.branches[0].geometry.area_m2", "out of range (got 0; expected a number > 0 and <= 10)"),
    ("geometry: {area_m2: 0.002}", "geometry: {area_m2: 0.002, position_m: [1, 2, 3]}",
     "13:48: loops.arm.branches[0].geometry.position_m", "a position is each patch's own"),
    ("link: l_hand}", "link: 'l hand'}", "16:102: loops.arm.branches[0].patches[1].geometry.link",
     "expected a frame name"),
    ("link: l_hand}", "lnk: l_hand}", "16:96: loops.arm.branches[0].patches[1].geometry.lnk",
     "did you mean 'link'?"),
])
def test_a_geometry_mistake_is_reported_where_it_was_written(old, new, where, message):
    with pytest.raises(ConfigError) as info:
        parse_layout(LAYOUT.replace(old, new), file="body.yaml")
    shown = str(info.value)
    assert f"body.yaml:{where}:" in shown and message in shown, shown


def test_contact_events_carry_their_patchs_geometry_and_only_what_the_layout_gives():
    layout = parse_layout(LAYOUT)
    bus = EventBus()
    bus.place_contacts({p.name: p.geometry.fields() for p in layout.patches()})
    a, c = bus.publish_many([ContactEvent("a", "start", 1.0, 0.5), ContactEvent("c", "start", 1.0, 0.5)])
    assert (a.link, a.position_m, a.normal, a.area_m2, a.body_part) == \
        ("l_forearm", (0.1, 0.0, 0.03), (0.0, 0.0, 1.0), 0.002, "left_arm")
    assert c.position_m is None and c.area_m2 is None and c.link == "l_forearm"


def test_a_contact_converts_to_a_tactile_contact_message_and_to_icubs_skin_contact():
    event = ContactEvent("a", "start", 1.0, 0.5, peak_w=2.5, energy_j=4.0, seq=7, wall_t=1797600000.25,
                         link="l_forearm", position_m=(0.1, 0.0, 0.03), normal=(0.0, 0.0, 1.0), body_part="left_arm")
    fields = tactile_contact(event)
    assert fields["header"] == {"frame_id": "l_forearm", "stamp": {"sec": 1797600000, "nanosec": 250000000}}
    assert fields["position"] == {"x": 0.1, "y": 0.0, "z": 0.03} and fields["normal"]["z"] == 1.0
    assert fields["wrench"]["force"] == {"x": 0.0, "y": 0.0, "z": 0.0} and fields["name"] == "a"

    class Vec:
        x = y = z = None

    class Msg:  # what a ROS message looks like to the converter: nested attributes
        def __init__(self):
            self.header = type("H", (), {"frame_id": "", "stamp": type("S", (), {"sec": 0, "nanosec": 0})()})()
            self.name, self.position, self.normal = "", Vec(), Vec()
            self.wrench = type("W", (), {"force": Vec(), "torque": Vec()})()
    msg = tactile_contact(event, Msg(), stamp_s=12.5, name="left/a")
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec, msg.name) == \
        ("l_forearm", 12, 500000000, "left/a")
    assert (msg.position.x, msg.normal.z, msg.wrench.torque.y) == (0.1, 1.0, 0.0)
    icub = icub_skin_contact(event)
    assert icub["bodyPart"] == "left_arm" and icub["CoP"] == [0.1, 0.0, 0.03] and icub["normalDir"] == [0, 0, 1.0]
    assert icub["taxelList"] == ["a"] and icub["force"] is None and icub["heatFlow_w"] == 2.5


def test_a_contacts_text_line_says_where_it_is():
    from skinframe.cli.control import describe_event
    event = ContactEvent("left.upper.top", "start", 301.4, 300.1, peak_w=3.5, energy_j=4.4, seq=1,
                         link="l_forearm", position_m=(0.06, 0.0, 0.035))
    assert "contact start left.upper.top touch at l_forearm (0.06, 0, 0.035) m (onset 300.1 s" in describe_event(event)
    assert " at " not in describe_event(ContactEvent("p", "start", 1.0, 0.5))
