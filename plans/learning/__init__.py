"""Training, tuning and exporting the learned sloshing models (seed §2.3), with torch and optuna
(the `train` extra). Nothing here imports `labd` or `drivers`; only the CLI imports this package,
and lazily, so a lab PC without torch runs everything else. Inference is `plans.models.learned`."""
