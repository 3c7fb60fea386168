//! Signal processing: FFT convolution and the STFT spectrogram (rustfft / realfft), with plans
//! built once and buffers reused.
