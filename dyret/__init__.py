"""The `dyret` command line: `dyret.cli` is the entry point and each subcommand is one module here
(`dyret.evolve`, `dyret.sim`, `dyret.robot`, `dyret.optimize`, ...), each with `configure(parser)` and
`run(args) -> int`. This package composes the agents (for example the robot agent with the testbed
for `dyret robot --emulate`); it may import every package of the project, and nothing imports it.
"""
