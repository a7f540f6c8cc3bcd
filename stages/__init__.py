"""One package per stage; each reads upstream artifacts and writes exactly one artifact."""
