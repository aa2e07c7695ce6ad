"""The paper's experiments: method comparison tables, figures, tuning."""
