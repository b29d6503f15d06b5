"""The paper's tables and figures, computed only from the results JSON files."""
