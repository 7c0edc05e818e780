"""The lowest floor: lifecycle, errors, the output policy, the sample record and the compile machinery."""
