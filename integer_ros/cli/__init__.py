"""The `integer-ros` command line: argparse lives here and nowhere below it."""
