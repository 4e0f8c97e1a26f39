"""The ``gearshift`` command line, on top of the env, the baselines and the agents.

It imports every other package of the project and none of them imports it (a test checks the
import graph): ``gearshift_cli.main`` is the console script, ``gearshift_cli.bench`` the
throughput benchmark behind ``gearshift bench``.
"""
