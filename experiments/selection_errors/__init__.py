"""Where the selector's errors fall, and whether any cut of the vote score removes them."""
