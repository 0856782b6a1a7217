from cavplan.cli import main

main()
