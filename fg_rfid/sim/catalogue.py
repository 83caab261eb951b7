"""The simulators' named scenarios and paths, apart from the simulators themselves, so that the
command line can offer them without loading the simulators."""

#: Named scenarios of ``simulate_handheld`` ([P1] section IV's experiments, a random walk, a pass-by).
SCENARIOS = ("exp1a", "exp1b", "exp1c", "exp2a", "exp2c", "random", "passby")
#: Named tag paths of ``simulate_fixed``.
PATHS = ("straight", "triangle", "random", "human")
