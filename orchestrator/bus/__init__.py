"""Everything that crosses Eclipse Zenoh: key expressions, messages, sessions."""
