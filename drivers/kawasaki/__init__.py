"""The Kawasaki MC004N / F60 driver: AS command channel, KRNX RTC stream and its emulator."""
