"""MCAP logs: the recorder writes them, the reader recovers and decodes them."""
