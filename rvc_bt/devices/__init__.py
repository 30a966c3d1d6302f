"""Device-side helpers of the executive: launching the embedded simulator as a child process."""
