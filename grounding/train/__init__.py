"""Training the grounders: frame caches (`cache`), augmentation, the trainer (`python -m
grounding.train`), the parts head's fit (`fit_head`) and the recipe of a committed checkpoint
(`make_default`). Nothing here is imported by inference."""
