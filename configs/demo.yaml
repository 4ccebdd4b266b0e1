# The embedded demo world (skyfix demo / make demo).
preset: demo
seed: 0
