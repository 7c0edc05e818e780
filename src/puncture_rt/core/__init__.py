"""The lowest floor: errors, the output policy and what every other package builds on."""
