"""The tick's blocks: controller laws, references, the supervisor and the fault injector."""
