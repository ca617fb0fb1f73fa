"""The torch networks: teacher, students, action head, polynomial activations. No training here."""
