"""Where results and state live: the artifact store and the SQLite state database."""
