"""SDL's virtual joystick through pygame's own SDL2, for tests with no hardware."""

from __future__ import annotations

import ctypes
import glob
import os

import pygame

SDL_JOYSTICK_TYPE_GAMECONTROLLER = 1


class VirtualJoystick:
    """A joystick SDL believes is plugged in; axes set as int16 (−32768…32767)."""

    def __init__(self, axes: int = 2, buttons: int = 8) -> None:
        libs = glob.glob(
            os.path.join(os.path.dirname(pygame.__file__), os.pardir, "pygame.libs", "libSDL2-*")
        )
        if not libs:  # a system SDL (e.g. a distro's pygame)
            libs = ["libSDL2-2.0.so.0"]
        sdl = ctypes.CDLL(libs[0])
        sdl.SDL_JoystickAttachVirtual.restype = ctypes.c_int
        sdl.SDL_JoystickAttachVirtual.argtypes = [ctypes.c_int] * 4
        sdl.SDL_JoystickDetachVirtual.restype = ctypes.c_int
        sdl.SDL_JoystickDetachVirtual.argtypes = [ctypes.c_int]
        sdl.SDL_JoystickOpen.restype = ctypes.c_void_p
        sdl.SDL_JoystickOpen.argtypes = [ctypes.c_int]
        sdl.SDL_JoystickClose.restype = None
        sdl.SDL_JoystickClose.argtypes = [ctypes.c_void_p]
        sdl.SDL_JoystickSetVirtualAxis.restype = ctypes.c_int
        sdl.SDL_JoystickSetVirtualAxis.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int16]
        sdl.SDL_JoystickSetVirtualButton.restype = ctypes.c_int
        sdl.SDL_JoystickSetVirtualButton.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
        self._sdl = sdl
        self.index = sdl.SDL_JoystickAttachVirtual(
            SDL_JOYSTICK_TYPE_GAMECONTROLLER, axes, buttons, 0
        )
        if self.index < 0:
            raise RuntimeError("SDL_JoystickAttachVirtual failed")
        self.handle = sdl.SDL_JoystickOpen(self.index)
        if not self.handle:
            raise RuntimeError("SDL_JoystickOpen failed")

    def axis(self, axis: int, value: int) -> None:
        self._sdl.SDL_JoystickSetVirtualAxis(self.handle, axis, value)

    def button(self, button: int, pressed: bool) -> None:
        self._sdl.SDL_JoystickSetVirtualButton(self.handle, button, int(pressed))

    def unplug(self) -> None:
        self._sdl.SDL_JoystickClose(self.handle)
        self._sdl.SDL_JoystickDetachVirtual(self.index)
