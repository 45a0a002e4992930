"""HTTP front end (arrives with issue 3)."""
