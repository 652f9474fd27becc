# Atari 100K: Gopher (paper Appendix E.2), 100K agent steps = 400K frames at frameskip 4.
# Needs the csdream-atari plugin: pip install ./plugins/csdream-atari
extends: atari100k_base
description: "Atari 100K Gopher (needs the csdream-atari plugin)"
simulator:
  game: gopher
