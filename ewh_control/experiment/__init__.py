"""The paper's experiment grid (Sec. 3) and its report."""
