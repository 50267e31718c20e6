"""What every command-line tool shares: XLA setup, the compilation cache, output folders, Ctrl-C."""
