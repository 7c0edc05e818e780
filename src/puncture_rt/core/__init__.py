"""The lowest floor: lifecycle, errors, the sample record and the compile machinery."""
