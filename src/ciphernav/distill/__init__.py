"""Knowledge distillation: data collection, Student1 and Student2, action heads, the filter sweep
and the FHE-aware student."""
