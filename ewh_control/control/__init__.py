"""Controllers and the decision rule: HC, RBC and the backup H (Eq. 10) on top of any policy."""
