"""What results become: the statistics reports rule by, figures, TensorBoard event files."""
