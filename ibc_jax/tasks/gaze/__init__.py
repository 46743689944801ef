"""The gaze-facilitation task: episodes and observation layout (`episodes`), the PD gaze env
(`env`), ASM / R² / SPARC (`metrics`)."""
