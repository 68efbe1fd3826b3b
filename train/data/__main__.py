"""`python -m train.data SUBCOMMAND`: generate a dataset (see train.data.jobs)."""

from train.data.jobs import main

if __name__ == "__main__":
    main()
