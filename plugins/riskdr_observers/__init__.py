"""riskdr's built-in observers (group ``riskdr.observers``): ``gaussian`` and ``delay``."""
