# The shipped demo box alone (rgbtrack/assets/objects/box): the one-object CPU training recipe
builtin: [box]
units: m
