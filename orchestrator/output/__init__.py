"""Results on disk (CSV + JSON), metrics tables and figures."""
