"""Step-response metrics: the rules every tool reports by."""
