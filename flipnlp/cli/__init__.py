"""The command line: ``flipnlp COMMAND``."""
