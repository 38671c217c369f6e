"""Safety: the guard every command passes through, and the watches of heaters, coolers and sensors that no plugin can turn off."""
