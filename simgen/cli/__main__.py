from simgen.cli import run

run()
