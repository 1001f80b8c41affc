"""The code's shape: function length, typed public signatures."""
