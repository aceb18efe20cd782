"""How a run is scored: its per-step trace and summary (`summary`), the same for every kind of run."""
