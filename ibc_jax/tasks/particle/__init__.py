"""The N-D particle task of the original IBC: pure env + oracle (`env`), gymnasium wrapper
(`gym`), pictures (`render`)."""
