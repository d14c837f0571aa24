# The demo objects shipped in rgbtrack/assets/objects (scripts/make_demo_objects.py), in metres
builtin: [box, can, bottle]
units: m
