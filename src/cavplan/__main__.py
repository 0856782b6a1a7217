"""`python -m cavplan`: the command line (the same as `cavplan`)."""

from cavplan.cli import main

main()
