"""The model-based expert that makes the demonstrations, and the optimal plan length it is judged by."""
