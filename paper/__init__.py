"""The paper's figures and the peer methods beside SAKE (run from a clone of the repository; not installed)."""
