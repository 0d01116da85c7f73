"""The lab's studies: each computes a result object, and a separate render() draws and writes it."""
