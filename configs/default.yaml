# The defaults, stated: every key here equals the built-in default (fusion/core/config.py).
# Other presets override only what differs.
preset: default
