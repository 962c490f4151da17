"""The DAQmx backend over nidaqmx 1.7.0 with its interpreter replaced by an autospec."""
