"""A small course where both wheels, two different slopes and level tops all matter.

A 12 deg ramp with a level top under the right wheel (wheel 1), then a steeper
22 deg ramp with a level top under the left wheel (wheel 2).  On it, with the
default gains and mu = 0.8, the closed form completes in about 3.6 s; wheel 2 lands
the harder (the larger slip), and wheel 2 on its ramp sets the largest friction
ratio, so a metric that forgets wheel 2 or its slope changes value.
"""

COURSE_TOML = """\
[course]
name = "mixed"
description = "right-wheel 12 deg ramp and top, then left-wheel 22 deg ramp and top"
friction = 0.8
length = 8.0

[[course.panel]]
x = 1.5
slope_deg = 12.0
length = 0.4
wheels = "right"
top_length = 0.3

[[course.panel]]
x = 3.5
slope_deg = 22.0
length = 0.5
wheels = "left"
top_length = 0.4
"""


def write_course(directory):
    path = directory / "mixed.toml"
    path.write_text(COURSE_TOML)
    return path
