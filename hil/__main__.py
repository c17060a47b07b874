"""`python -m hil` is the `hil` command."""
from hil.cli import command_line

if __name__ == "__main__":  # not when a spawned process (a Dask worker) imports it as __mp_main__
    command_line()
