"""The leader's adaptive tracker and the virtual reference robot it tracks."""
