"""Every command of ``dsa-mj`` and its options, declared once: the top floor."""
