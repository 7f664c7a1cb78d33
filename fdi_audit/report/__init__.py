"""Output formats: JSON contract and the human summary."""
