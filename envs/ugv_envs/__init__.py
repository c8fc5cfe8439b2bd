"""UGV path-tracking environments."""
