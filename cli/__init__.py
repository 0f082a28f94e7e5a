"""The `animkit` command (click). Parses arguments, calls the library, reports. Nothing else."""
