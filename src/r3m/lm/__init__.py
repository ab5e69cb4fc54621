"""Language-model side of r3m (TRL trainers). Needs the text extra: transformers, trl."""
