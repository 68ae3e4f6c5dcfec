"""U-Chain MARL: relay chains of nano-drones that keep a radio link alive underground."""

__version__ = "0.1.0"
