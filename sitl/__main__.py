import sys

try:
    from sitl.cli import main
except KeyboardInterrupt:  # Ctrl-C while the program is still loading: one line, as anywhere else
    sys.stderr.write("sitl: interrupted\n")
    sys.exit(130)

sys.exit(main())
