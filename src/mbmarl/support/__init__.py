"""What every layer uses: the one-line error type, signals as interrupts, progress lines."""
