"""Optional speech plug-ins of the assistant: text-to-speech for its questions and speech-to-text
for the answers (the seed used pyttsx3 and a speech-recognition service). Neither is a
requirement of nrp: each plug-in loads its package when asked for and says what is missing.

::

    say = text_to_speech()          # pyttsx3 (pip install pyttsx3; an engine such as espeak-ng)
    say("What task do you want me to help with?")
    listen = speech_to_text()       # SpeechRecognition (pip install SpeechRecognition) and a microphone
    text = listen()
"""
from __future__ import annotations

from typing import Callable

from nrp.formats.errors import Unavailable

__all__ = ["speech_to_text", "text_to_speech"]


def text_to_speech() -> Callable[[str], None]:
    """A function speaking a text aloud (pyttsx3); :class:`Unavailable` without the package or an engine."""
    try:
        import pyttsx3
        engine = pyttsx3.init()
    except Exception as exc:  # ImportError, or no speech engine (pyttsx3 raises its own kinds)
        raise Unavailable("speech", f"text-to-speech needs the optional package pyttsx3 and a speech engine such "
                                    f"as espeak-ng ({type(exc).__name__}: {exc})") from None

    def say(text: str) -> None:
        engine.say(text)
        engine.runAndWait()

    return say


def speech_to_text() -> Callable[[], str]:
    """A function listening for one answer on the microphone (SpeechRecognition); :class:`Unavailable`
    without the package or a microphone."""
    try:
        import speech_recognition as sr
        recognizer, microphone = sr.Recognizer(), sr.Microphone()
    except Exception as exc:  # ImportError, or no audio device
        raise Unavailable("speech", f"speech-to-text needs the optional package SpeechRecognition and a "
                                    f"microphone ({type(exc).__name__}: {exc})") from None

    def listen() -> str:
        with microphone as source:
            audio = recognizer.listen(source)
        try:
            return recognizer.recognize_google(audio)
        except sr.UnknownValueError:
            return ""

    return listen
