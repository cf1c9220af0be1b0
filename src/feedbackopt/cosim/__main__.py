"""``python -m feedbackopt.cosim HOST:PORT [--remote]``: serve a controller simulator to mosaik."""

from .mosaik import main

if __name__ == "__main__":
    main()
