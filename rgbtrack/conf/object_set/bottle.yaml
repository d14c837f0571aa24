# The shipped demo bottle alone (rgbtrack/assets/objects/bottle): textured, no symmetries
builtin: [bottle]
units: m
