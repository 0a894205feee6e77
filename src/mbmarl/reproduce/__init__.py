"""``mbmarl reproduce``: every experiment of the paper from one command, with confidence
intervals and verdicts, resumable cell by cell, locally or on Ray."""
